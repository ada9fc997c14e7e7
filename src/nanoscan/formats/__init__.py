"""Shared formats and helpers: the bottom layer every other part of nanoscan imports.

Nothing here imports another nanoscan package (only ``nanoscan.errors``). The modules:

- ``formats.files``: atomic writes (``atomic_path``, ``write_text_atomic``, ``write_json_atomic``,
  ``write_bytes_atomic``, ``save_figure``), output checks before the work (``check_outputs``),
  multi-file runs swapped in as a set (``run_set``), and readers that fail in one line
  (``read_text``, ``read_json``, ``parse_json``);
- ``formats.frf_csv``: the 2x2 ``FRF`` object and its CSV reader/writer;
- ``formats.lti_json``: ``nanoscan.lti/1`` model files;
- ``formats.controller_json``: ``nanoscan.controller/1`` controller files and ``Controller``;
- ``formats.jsonvalue``: ``jsonable``, the one JSON-value converter;
- ``AXES``: the two axes, in the order of every 2-vector and 2x2 matrix.
"""
from __future__ import annotations

#: The two axes of an XY stage, in the order of every 2-vector and 2x2 matrix of nanoscan.
AXES = ("x", "y")

from nanoscan.formats import controller_json, files, frf_csv, lti_json  # noqa: E402  (AXES first, for readers)
from nanoscan.formats.controller_json import Controller  # noqa: E402
from nanoscan.formats.files import (  # noqa: E402
    atomic_path, check_outputs, parse_json, read_json, read_text, run_set, save_figure, write_bytes_atomic,
    write_json_atomic, write_text_atomic,
)
from nanoscan.formats.frf_csv import CHANNELS, FRF, read_frf_csv, write_frf_csv  # noqa: E402
from nanoscan.formats.jsonvalue import jsonable  # noqa: E402

__all__ = [
    "AXES", "CHANNELS", "Controller", "FRF", "atomic_path", "check_outputs", "controller_json", "jsonable",
    "lti_json", "parse_json", "read_frf_csv", "read_json", "read_text", "run_set", "save_figure",
    "write_bytes_atomic", "write_frf_csv", "write_json_atomic", "write_text_atomic",
]
