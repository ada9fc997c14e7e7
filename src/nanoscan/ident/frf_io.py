"""Old home of the FRF object and its CSV format; they live in ``nanoscan.formats.frf_csv`` now.

``nanoscan.ident.frf_io.FRF``, ``read_frf_csv``, ``write_frf_csv``, ``CHANNELS`` (and
``nanoscan.ident.read_frf_csv`` etc., as the docs show) stay importable.
"""
from nanoscan.formats.frf_csv import CHANNELS, FRF, INDEX, _INDEX, read_frf_csv, write_frf_csv  # noqa: F401
