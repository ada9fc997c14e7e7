"""CPU and wall seconds of the commands of issue 19 item 3 on yong2009, this tree beside a reference commit.

Each command runs as a user runs it (``python -m nanoscan ...``, a fresh process, imports included)
with one BLAS thread (``OPENBLAS_NUM_THREADS=1``, as ``make`` sets it), once in this tree and once
in a ``git worktree`` of ``--ref`` (default ``HEAD``; the C extension is copied in). CPU is the
child's user + system time (``getrusage``), so a busy machine inflates the wall figure more than
the CPU one. Both trees get the same inputs: the FRF and the paper controller written by this
tree's ``reproduce``. The ``mu bound`` row times ``nanoscan.robust.mu_bound`` alone inside its
process (imports excluded). ``--no-threads-env`` also runs every command without the variable.
``--profile`` writes one cProfile file per command and tree and prints where the time goes (the
figures of ``docs/performance.md``).

    PYTHONPATH=src OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_commands.py --ref 06f2bcf --profile
"""
from __future__ import annotations

import argparse
import os
import pstats
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: command -> (argv after ``python -m nanoscan``, CPU target [s]); {w} is the work folder
COMMANDS = {
    "reproduce": (["reproduce", "--out", "{w}/reproduce", "--quiet"], 30.0),
    "identify --order auto": (["identify", "{w}/inputs/frf.csv", "--order", "auto", "--out", "{w}/identify/model.json",
                               "--no-plots"], 2.0),
    "design --weights auto": (["design", "yong2009", "--weights", "auto", "--out", "{w}/design/controller.json"], 10.0),
    "robust (paper design)": (["robust", "{w}/inputs/controller.json", "--stage", "yong2009", "--no-plots",
                               "--out", "{w}/robust.json"], 20.0),
}
MU_SNIPPET = ("import time; from nanoscan.stage import load; from nanoscan.formats import controller_json as cj; "
              "from nanoscan.robust import mu_bound; st = load('yong2009'); c = cj.load(r'{w}/inputs/controller.json'); "
              "t = time.process_time(); r = mu_bound(st, c); print('MU', time.process_time() - t, r.peak, r.peak_hz)")
MU_TARGET_S = 5.0


def ref_tree(commit: str) -> Path:
    """Return the ``src`` folder of a worktree of ``commit`` under /tmp (made once, with the C extension copied in)."""
    sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", commit], check=True,
                         capture_output=True, text=True).stdout.strip()
    tree = Path(f"/tmp/nanoscan-bench-{sha}")
    if not tree.exists():
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), sha], check=True,
                       capture_output=True)
    for so in (ROOT / "src" / "nanoscan").glob("_core*.so"):
        shutil.copy2(so, tree / "src" / "nanoscan" / so.name)
    return tree / "src"


def run(src: Path, args: list, *, threads_env: bool, profile: Path | None = None) -> tuple:
    """Return (cpu_s, wall_s, stdout) of ``python [-m cProfile -o profile] -m nanoscan args`` with ``src`` first on the path."""
    env = dict(os.environ, PYTHONPATH=str(src))
    if threads_env:
        env["OPENBLAS_NUM_THREADS"] = "1"
    else:
        env.pop("OPENBLAS_NUM_THREADS", None)
    pre = ["-m", "cProfile", "-o", str(profile)] if profile else []
    cmd = [sys.executable, *pre, "-m", "nanoscan", *args] if args[0] != "-c" else [sys.executable, *args]
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd="/tmp")
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    failed = out.returncode != 0
    if args[0] == "reproduce":
        failed = failed or "failed_step" in (Path(args[2]) / "metrics.json").read_text()
    if failed:
        raise RuntimeError(f"{' '.join(args[:2])} failed in {src}: {out.stderr.strip().splitlines()[-3:]}")
    return (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime), wall, out.stdout


def inputs(work: Path) -> None:
    """Write the shared inputs (FRF, paper controller) with this tree's ``reproduce``."""
    run(ROOT / "src", ["reproduce", "--out", str(work / "inputs"), "--quiet"], threads_env=True)


def top(profile: Path, n: int = 8) -> list:
    """Return text lines of ``profile``: its total, then the ``n`` functions with the most own time (any module)."""
    st = pstats.Stats(str(profile))
    rows = sorted(((v[2], v[3], v[1], k) for k, v in st.stats.items()), reverse=True)
    out = [f"      total {st.total_tt:.2f} s (profiled; own time, cumulative time, calls):"]
    for tot, cum, calls, (path, line, name) in rows[:n]:
        short = path.split("/nanoscan/")[-1] if "/nanoscan/" in path else path.split("/")[-1]
        out.append(f"      {tot:6.2f} s own {cum:7.2f} s cum {calls:8d}  {short}:{line} {name}")
    return out


def steps(profile: Path, names: tuple) -> list:
    """Return text lines of the cumulative time of the nanoscan functions named in ``names`` (module:function)."""
    st = pstats.Stats(str(profile))
    out = []
    for (path, line, name), v in sorted(st.stats.items(), key=lambda kv: -kv[1][3]):
        short = path.split("/nanoscan/")[-1] if "/nanoscan/" in path else ""
        if f"{short.removesuffix('.py')}:{name}" in names:
            out.append(f"      {v[3]:7.2f} s cum  {short}:{line} {name}")
    return out


#: the steps whose cumulative time the profile lists per command
STEPS = ("robust/boundary:boundary", "robust/boundary:pair_boundary", "robust/margins:disk_margins",
         "robust/margins:classical_margins", "robust/mu:mu_bound", "sim/loop:spectral_radius",
         "design/auto:search_bandwidth", "design/axis:choose_wu", "design/synth:hinfsyn",
         "design/verification:verify", "ident/identify:_fit_auto", "ident/refine:refine",
         "ident/subspace:subspace_basis", "experiments/reproduce:run_steps", "scan/run:simulate_raster",
         "robust/report:report_section", "experiments/beyond:step")


def bench(name: str, trees: dict, work: Path, *, threads_env: bool, profile: bool) -> dict:
    """Return {tree: (cpu, wall)} of one command (or of the mu bound), printing its profile when asked."""
    res = {}
    for label, src in trees.items():
        w = work / label
        w.mkdir(parents=True, exist_ok=True)
        if not (w / "inputs").exists():
            (w / "inputs").symlink_to(work / "inputs")
        if name == "mu bound":
            cpu, wall, out = run(src, ["-c", MU_SNIPPET.format(w=w)], threads_env=threads_env)
            line = next(s for s in out.splitlines() if s.startswith("MU"))
            cpu = float(line.split()[1])
            res[label] = (cpu, wall, f"peak {float(line.split()[2]):.6f} at {float(line.split()[3]):.1f} Hz")
            continue
        args = [a.format(w=w) for a in COMMANDS[name][0]]
        prof = work / f"{label}-{name.split()[0]}.prof" if profile else None
        cpu, wall, _ = run(src, args, threads_env=threads_env, profile=prof)
        res[label] = (cpu, wall, "")
        if prof:
            print(f"  {name} [{label}] where the time goes (cProfile, with its overhead):")
            print("\n".join(top(prof) + steps(prof, STEPS)))
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ref", default="HEAD", help="reference commit (default HEAD)")
    ap.add_argument("--work", default="/tmp/nanoscan-bench-work", help="work folder (default %(default)s)")
    ap.add_argument("--profile", action="store_true", help="also profile each command (cProfile) and print the top functions")
    ap.add_argument("--no-threads-env", action="store_true", help="also run without OPENBLAS_NUM_THREADS")
    args = ap.parse_args()
    work = Path(args.work)
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    inputs(work)
    trees = {"ref": ref_tree(args.ref), "new": ROOT / "src"}
    envs = [True] + ([False] if args.no_threads_env else [])
    print(f"yong2009, reference {args.ref} vs this tree; CPU = user + system of the process [s]")
    print(f"  {'command':24s} {'BLAS env':>8s} {'CPU ref':>8s} {'CPU new':>8s} {'ratio':>6s} "
          f"{'wall ref':>8s} {'wall new':>8s} {'target':>7s}  met")
    for threads_env in envs:
        for name in [*COMMANDS, "mu bound"]:
            r = bench(name, trees, work, threads_env=threads_env, profile=args.profile and threads_env)
            target = MU_TARGET_S if name == "mu bound" else COMMANDS[name][1]
            (cr, wr, _), (cn, wn, note) = r["ref"], r["new"]
            print(f"  {name:24s} {'1' if threads_env else 'unset':>8s} {cr:8.2f} {cn:8.2f} {cr / cn:6.2f} "
                  f"{wr:8.2f} {wn:8.2f} {target:7.0f}  {'yes' if cn <= target else 'NO'}  {note}", flush=True)


if __name__ == "__main__":
    main()
