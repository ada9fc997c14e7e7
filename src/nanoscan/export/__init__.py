"""Deployable controllers: C99 code generation, accurate realizations, test vectors.

``export_c(controller, out_dir)`` writes ``NAME.h`` / ``NAME.c``; ``realize`` gives the
modal delta-form realization behind them; ``run_reference`` models the generated step in
Python; ``running_error_bound`` bounds the float32 error. ``nanoscan export-c`` is the CLI.
"""
from nanoscan.export.bounds import FloatErrorBound, float32_error_bound, running_error_bound
from nanoscan.export.codegen import Generated, check_prefix, generate_ss
from nanoscan.export.exporter import ExportResult, export_c, output_limits, vector_inputs, write_vectors
from nanoscan.export.realize import Block, Realization, realize, stacked_ss
from nanoscan.export.reference import ReferenceRun, run_reference

__all__ = [
    "Block", "ExportResult", "FloatErrorBound", "Generated", "Realization", "ReferenceRun",
    "check_prefix", "export_c", "float32_error_bound", "generate_ss", "output_limits", "realize",
    "run_reference", "running_error_bound", "stacked_ss", "vector_inputs", "write_vectors",
]
