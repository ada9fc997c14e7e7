import subprocess
import sys

import pytest


@pytest.fixture
def run_cli():
    """Run ``nanoscan ARGS`` as a user does (a subprocess); return CompletedProcess."""
    def run(*args, check=False, timeout=600):
        proc = subprocess.run([sys.executable, "-m", "nanoscan", *map(str, args)],
                              capture_output=True, text=True, timeout=timeout)
        if check and proc.returncode != 0:
            raise AssertionError(f"nanoscan {' '.join(map(str, args))} failed ({proc.returncode}):\n{proc.stderr}")
        return proc
    return run
