#!/usr/bin/env python3
"""Re-run the mutations of docs/testing.md: each one applied to a copy of src/, with its catching tests.

Each mutant is a text substitution in one file of a temporary copy of ``src/`` (the checkout is never
touched); the tests named for it run with ``PYTHONPATH`` pointing at that copy. A mutant is *caught*
when those tests fail, *missed* when they pass. First the same tests run on an unmutated copy:
they must pass there, or the table means nothing.

    python scripts/mutants.py                 # all mutants (make mutants)
    python scripts/mutants.py verify-sweep-norm boundary-tol-x300   # some of them
    python scripts/mutants.py --list

Exit status 0 when every mutant is caught, 1 when one is missed or its text is no longer in the
file (the list must follow the code), 2 when the baseline fails.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Mutant:
    name: str
    path: str            # relative to src/
    old: str
    new: str
    tests: tuple         # pytest node ids or files, relative to the repository
    count: int = 1       # occurrences of ``old`` that are replaced (all must be there)


V = "tests/test_verification_oracle.py"
T1 = "tests/test_table1_quick.py"
BT = "tests/test_boundary_tolerance.py"
NC = "tests/test_noise_cli.py"

MUTANTS = (
    Mutant("verify-sweep-norm", "nanoscan/design/verification.py",
           "n_sw, _ = lft_sweep_norm(P, K, nmeas, ncon)", "n_sw = n_bs", (V,)),
    Mutant("noise-density-x2-preset", "nanoscan/stage/presets/yong2009.toml",
           "noise_m_per_rthz = 3.2e-11", "noise_m_per_rthz = 6.4e-11", (T1, NC), count=2),
    Mutant("noise-sigma-x2-sim", "nanoscan/sim/coeffs.py",
           '"noise_sigma_v": ax.sensor.noise_m_per_rthz', '"noise_sigma_v": 2 * ax.sensor.noise_m_per_rthz', (T1, NC)),
    Mutant("table1-true-position", "nanoscan/experiments/reproduce.py",
           '{k: m["y_line_rms_measured_nm"] for k, m in extra[loop].items()}',
           '{k: m["y_line_rms_true_nm"] for k, m in extra[loop].items()}', (T1,)),
    Mutant("metrics-measured-is-true", "nanoscan/scan/metrics.py",
           '("measured", meas[window])', '("measured", pos[window])', (T1,)),
    Mutant("boundary-tol-x300", "nanoscan/robust/boundary.py",
           "tol = rel_tol if log else rel_tol * max(1.0, abs(fro(good)))",
           "tol = 300 * (rel_tol if log else rel_tol * max(1.0, abs(fro(good))))", (BT,)),
    Mutant("boundary-default-tol-x300", "nanoscan/robust/boundary.py",
           "rel_tol: float = 1e-4, step", "rel_tol: float = 3e-2, step", (BT,)),
    Mutant("noise-line-sigma-smaller", "nanoscan/noise/analysis.py",
           'basis = "true" if a["true_sigma_m"] > a["projected_sigma_m"] else "projected"',
           'basis = "true" if a["true_sigma_m"] < a["projected_sigma_m"] else "projected"', (NC,)),
    Mutant("noise-summary-wrong-figure", "nanoscan/cli/noise.py",
           "simulated closed-loop motion  sigma {doc['true_sigma_nm']:7.3f}",
           "simulated closed-loop motion  sigma {doc['projected_sigma_nm']:7.3f}", (NC,)),
)


def _copy_src(dest: Path) -> Path:
    src = dest / "src"
    shutil.copytree(ROOT / "src", src, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    if not list((src / "nanoscan").glob("_core*.so")):
        # A clean checkout has no built extension in src/: take the installed one (make install).
        import importlib.util
        spec = importlib.util.find_spec("nanoscan._core")
        if spec is None or not spec.origin:
            sys.exit("mutants: no nanoscan._core built (run make install, or build _core into src/nanoscan)")
        shutil.copy2(spec.origin, src / "nanoscan")
    return src


def _apply(src: Path, m: Mutant) -> str | None:
    """Apply ``m`` to the copy; return None, or why it could not be applied."""
    f = src / m.path
    if not f.exists():
        return f"{m.path} not found"
    text = f.read_text()
    n = text.count(m.old)
    if n != m.count:
        return f"{m.path}: the text occurs {n} times, expected {m.count}"
    f.write_text(text.replace(m.old, m.new))
    return None


def _pytest(src: Path, tests, timeout: float) -> tuple[bool, str]:
    """Run ``tests`` against the copy ``src``; return (passed, the last lines of the output)."""
    env = dict(os.environ, PYTHONPATH=str(src), OPENBLAS_NUM_THREADS="1", PYTHONDONTWRITEBYTECODE="1")
    cmd = [sys.executable, "-m", "pytest", "-q", "-rfE", "-p", "no:cacheprovider", "-m", "not browser", *tests]
    try:
        p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return False, f"timeout after {timeout:g} s"
    lines = [ln for ln in p.stdout.strip().splitlines() if ln.strip()]
    failed = [ln.split()[1].split("/")[-1].split(" - ")[0] for ln in lines if ln.startswith(("FAILED ", "ERROR "))]
    tail = lines[-1] if lines else p.stderr.strip()[-200:]
    return p.returncode == 0, tail + ("; failed: " + ", ".join(failed) if failed else "")


def _check_imports_copy(src: Path) -> None:
    """Refuse to run when the copy would not be the one imported (e.g. nanoscan installed editable)."""
    env = dict(os.environ, PYTHONPATH=str(src))
    out = subprocess.run([sys.executable, "-c", "import nanoscan; print(nanoscan.__file__)"], cwd=ROOT, env=env,
                         capture_output=True, text=True).stdout.strip()
    if not out.startswith(str(src)):
        sys.exit(f"mutants: PYTHONPATH={src} imports nanoscan from {out!r}, not the copy")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="mutants to run (default: all)")
    ap.add_argument("--list", action="store_true", help="list the mutants and their tests")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per pytest run (default 600)")
    args = ap.parse_args(argv)
    chosen = [m for m in MUTANTS if not args.names or m.name in args.names]
    unknown = set(args.names) - {m.name for m in MUTANTS}
    if unknown:
        ap.error(f"unknown mutant(s): {', '.join(sorted(unknown))}; --list shows them")
    if args.list:
        for m in chosen:
            print(f"{m.name:28s} {m.path}: {m.old!r} -> {m.new!r}  [{', '.join(m.tests)}]")
        return 0
    tests = sorted({t for m in chosen for t in m.tests})
    with tempfile.TemporaryDirectory(prefix="nanoscan-mut-base-") as d:
        src = _copy_src(Path(d))
        _check_imports_copy(src)
        t0 = time.time()
        ok, tail = _pytest(src, tests, args.timeout)
        print(f"baseline (unmutated copy): {'pass' if ok else 'FAIL'}  {time.time() - t0:5.1f} s  {tail}", flush=True)
        if not ok:
            return 2
    missed = 0
    print(f"{'mutant':28s} {'result':8s} {'time':>7s}  tests")
    for m in chosen:
        with tempfile.TemporaryDirectory(prefix=f"nanoscan-mut-{m.name}-") as d:
            src = _copy_src(Path(d))
            why = _apply(src, m)
            if why:
                print(f"{m.name:28s} {'STALE':8s} {'':>7s}  {why}", flush=True)
                missed += 1
                continue
            t0 = time.time()
            ok, tail = _pytest(src, m.tests, args.timeout)
            result = "missed" if ok else "caught"
            missed += ok
            print(f"{m.name:28s} {result:8s} {time.time() - t0:6.1f}s  {tail}", flush=True)
    print(f"{len(chosen) - missed} of {len(chosen)} mutants caught")
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
