"""Old home of the file helpers; they live in ``nanoscan.formats.files`` now (re-exported here)."""
from nanoscan.formats.files import (  # noqa: F401
    atomic_path, check_outputs, read_json, read_text, run_set, save_figure, write_bytes_atomic, write_json_atomic,
    write_text_atomic,
)
