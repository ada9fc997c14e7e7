"""Deployable controllers: C99 code generation, accurate realizations, test vectors.

``export_c(controller, out_dir)`` writes ``NAME.h`` / ``NAME.c``; ``realize`` gives the
modal delta-form realization behind them; ``run_reference`` models the generated step in
Python; ``running_error_bound`` bounds the float32 error. ``nanoscan export-c`` is the CLI.
The q31/q15 integer controller: ``fixed_realization`` (word lengths and scaling, the exact
integer step ``FixedStep`` / ``run_fixed``, ``fixed_report``), its C (``export_fixed_c``), its
Verilog (``export_hdl``) and the closed loop with it (``simulate_fixed``, ``integer_loop``).
"""
# Not in __all__, imported here only for callers that still import them from the package
# (undocumented helpers: import them from their modules): stacked_ss.
from nanoscan.export.bounds import FloatErrorBound, float32_error_bound, running_error_bound
from nanoscan.export.codegen import Generated, generate_ss
from nanoscan.export.exporter import ExportResult, export_c, write_vectors
from nanoscan.export.fixed import FixedRealization, FixedStep, fixed_realization, fixed_report, run_fixed
from nanoscan.export.fixed_loop import integer_loop, simulate_fixed
from nanoscan.export.hdl import export_hdl
from nanoscan.export.qformat import export_fixed_c
from nanoscan.export.realize import Realization, realize, stacked_ss
from nanoscan.export.reference import ReferenceRun, run_reference

__all__ = [
    "ExportResult", "FixedRealization", "FixedStep", "FloatErrorBound", "Generated", "Realization", "ReferenceRun",
    "export_c", "export_fixed_c", "export_hdl", "fixed_realization", "fixed_report", "float32_error_bound",
    "generate_ss", "integer_loop", "realize", "run_fixed", "run_reference", "running_error_bound",
    "simulate_fixed", "write_vectors",
]
