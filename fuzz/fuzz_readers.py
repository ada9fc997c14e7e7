"""Coverage-guided fuzzing (atheris, libFuzzer) of nanoscan's file readers.

The first byte of an input chooses the reader, the rest is the file's content:
0 stage TOML (``nanoscan.stage.load``), 1 FRF CSV (``formats.frf_csv.read_frf_csv``),
2 model JSON (``formats.lti_json.load``), 3 controller JSON (``formats.controller_json.load``).
An input passes when the reader returns a result or raises one of nanoscan's errors
(``NanoscanError``, ``FileNotFoundError``) with a one-line message; any other exception is a
crash that libFuzzer reports and saves (``crash-*``).

Run (libFuzzer arguments; new inputs are added to the corpus directory given first)::

    PYTHONPATH=src python fuzz/fuzz_readers.py fuzz/corpus/readers -max_total_time=60
    PYTHONPATH=src python fuzz/fuzz_readers.py -runs=0 fuzz/corpus/readers    # replay the corpus only
"""
import os
import sys
import tempfile

import atheris

import control  # noqa: F401  (imported up front: its ~1 s import would count as the first input's time)

with atheris.instrument_imports(include=["nanoscan", "tomllib", "json", "csv"]):
    import nanoscan.stage as st
    from nanoscan.errors import NanoscanError
    from nanoscan.formats import controller_json, lti_json
    from nanoscan.formats.frf_csv import read_frf_csv

_DIR = tempfile.mkdtemp(prefix="nanoscan-fuzz-")
_READERS = (
    ("stage.toml", st.load),
    ("frf.csv", read_frf_csv),
    ("model.json", lti_json.load),
    ("controller.json", controller_json.load),
)


def TestOneInput(data: bytes) -> None:
    """Feed ``data[1:]`` as a file to the reader chosen by ``data[0]``."""
    if not data:
        return
    name, reader = _READERS[data[0] % len(_READERS)]
    path = os.path.join(_DIR, name)
    with open(path, "wb") as fh:
        fh.write(data[1:])
    try:
        reader(path)
    except (NanoscanError, FileNotFoundError) as exc:
        msg = str(exc)
        if not msg.strip() or "\n" in msg:
            raise AssertionError(f"{type(exc).__name__} message is not one line: {msg[:200]!r}") from exc


def main() -> None:
    sys.setrecursionlimit(max(sys.getrecursionlimit(), 1000))
    atheris.Setup(sys.argv, TestOneInput)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
