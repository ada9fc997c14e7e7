"""Deployable controllers: C99 code generation, accurate realizations, test vectors.

``export_c(controller, out_dir)`` writes ``NAME.h`` / ``NAME.c``; ``realize`` gives the
modal delta-form realization behind them; ``run_reference`` models the generated step in
Python; ``running_error_bound`` bounds the float32 error. ``nanoscan export-c`` is the CLI.
The q31/q15 integer controller lives in ``nanoscan.export.fixed`` (its C in ``.qformat``, its
Verilog in ``.hdl``, the closed loop with it in ``.fixed_loop``); import it from those modules.
"""
# Not in __all__, imported here only for callers that still import them from the package
# (undocumented helpers: import them from their modules): stacked_ss.
from nanoscan.export.bounds import FloatErrorBound, float32_error_bound, running_error_bound
from nanoscan.export.codegen import Generated, generate_ss
from nanoscan.export.exporter import ExportResult, export_c, write_vectors
from nanoscan.export.realize import Realization, realize, stacked_ss
from nanoscan.export.reference import ReferenceRun, run_reference

__all__ = [
    "ExportResult", "FloatErrorBound", "Generated", "Realization", "ReferenceRun", "export_c",
    "float32_error_bound", "generate_ss", "realize", "run_reference", "running_error_bound", "write_vectors",
]
