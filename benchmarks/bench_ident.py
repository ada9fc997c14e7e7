"""Identification benchmark: speed, and accuracy side by side with an independent fit.

1. Speed: a 14th-order 2x2 model from 2,000 frequency points (target < 2 s for the subspace
   fit plus the LM refinement).
2. Speed of ``identify(order="auto")`` on 4,092-point 2x2 FRFs (the paper's experiment: 20 s of
   random noise at 40 kHz, 2.44 Hz lines, 10 Hz - 10 kHz) of yong2009 and of stages drawn at
   random (:func:`random_stage`), against the code as it was at commit d9c6143 (before the
   per-channel normal equations and the single QR/SVD), loaded from git into a scratch package:
   CPU time, best of ``--repeat``, new vs old with the ratio, and the chosen order, the worst
   channel's relative error and the first resonances of both (target <= 2 s on one core).
3. Accuracy: our subspace + LM fit against a Sanathanan-Koerner (SK) iteration written here
   (common-denominator 2x2 rational fit, linearized least squares re-weighted by the previous
   denominator; Sanathanan & Koerner, IEEE TAC 8(1), 1963), on the same data: the exact
   yong2009 FRF and the simulated measurement at the paper's settings. Printed side by side:
   the relative error per channel and the worst resonance frequency / damping error against
   the stage's known modes.

4. The whole command, start-up included: ``nanoscan identify FRF.csv --order auto --out DIR``
   with ``--no-plots`` and with its two figures, in a fresh interpreter (``python -m nanoscan``,
   OPENBLAS_NUM_THREADS=1), on the paper's experiment for yong2009 and for stages of the
   documented family (:func:`nanoscan.stage.family.random_stage`), against the source tree at
   commit 899df94 (before the start-up cuts; ``git archive`` into a scratch directory, the
   compiled core copied in): CPU seconds (user + sys of the child), best of ``--repeat``, side
   by side with the ratio, whether the two model.json files are identical, and the CPU of
   ``identify --help`` (start-up alone). Target: <= 2 s (issue 11 item 6).

Run: OPENBLAS_NUM_THREADS=1 PYTHONPATH=src .venv/bin/python benchmarks/bench_ident.py [--stages 6] [--repeat 3]
(``--only auto`` runs section 2 alone, ``--only command`` section 4).
"""
from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import nanoscan
from nanoscan.formats import write_frf_csv
from nanoscan.ident import FRF, frf_experiment, identify, reduce_to_design
from nanoscan.ident.identification import fit_metrics
from nanoscan.stage import load
from nanoscan.stage.family import random_stage as family_stage


# -- the peer: Sanathanan-Koerner, written independently of nanoscan.ident --------------------------
def sk_fit(freq_hz, G, degree, iterations=30):
    """Return (poles [rad/s], G_fit) of a common-denominator SK fit of ``degree`` to G (K, 2, 2)."""
    w = 2 * np.pi * np.asarray(freq_hz)
    w0 = w.max()
    s = 1j * w / w0
    K = s.size
    V = s[:, None] ** np.arange(degree + 1)[None, :]          # monomials in s / w0
    d = np.ones(degree + 1, complex)
    d[:-1] = 0.0                                                # start: d(s) = s^n ... replaced below
    weight = np.ones(K)
    n_num = degree + 1
    for _ in range(iterations):
        rows, rhs = [], []
        # unknowns: 4 numerators (degree+1 each), then denominator coefficients 0..degree-1 (monic)
        for ab in range(4):
            a, b = divmod(ab, 2)
            g = G[:, a, b]
            blk = np.zeros((K, 4 * n_num + degree), complex)
            blk[:, ab * n_num:(ab + 1) * n_num] = V
            blk[:, 4 * n_num:] = -g[:, None] * V[:, :degree]
            rows.append(blk * weight[:, None])
            rhs.append(g * V[:, degree] * weight)
        X = np.vstack(rows)
        y = np.concatenate(rhs)
        Xr = np.vstack([X.real, X.imag])
        yr = np.concatenate([y.real, y.imag])
        sc = np.linalg.norm(Xr, axis=0)
        sc[sc == 0] = 1
        theta = np.linalg.lstsq(Xr / sc, yr, rcond=None)[0] / sc
        den = np.concatenate([theta[4 * n_num:], [1.0]])
        weight = 1.0 / np.abs(V @ den)
    nums = theta[:4 * n_num].reshape(4, n_num)
    dv = V @ den
    Gf = np.zeros_like(G)
    for ab in range(4):
        a, b = divmod(ab, 2)
        Gf[:, a, b] = (V @ nums[ab]) / dv
    poles = np.roots(den[::-1]) * w0
    return poles, Gf


def mode_errors(stage, poles):
    """Return (worst relative frequency error, worst relative damping error) over the stage's
    distinct modes (x2/y2 and x3/y3 share frequency and damping, so one pole may serve both:
    a common-denominator fit represents them so), each matched to its nearest pole."""
    poles = poles[poles.imag > 0]
    fz = np.abs(poles) / (2 * np.pi)
    zz = -poles.real / np.abs(poles)
    distinct = sorted({(m.freq_hz, m.damping) for m in stage.modes})
    ef, ez = 0.0, 0.0
    for f0, z0 in distinct:
        k = int(np.argmin(np.abs(fz - f0)))
        ef = max(ef, abs(fz[k] / f0 - 1))
        ez = max(ez, abs(zz[k] / z0 - 1))
    return ef, ez


def speed():
    stage = load("yong2009")
    f = np.geomspace(10, 10000, 2000)
    rng = np.random.default_rng(0)
    G = stage.frf(f)
    G = G * (1 + 0.01 * (rng.normal(size=G.shape) + 1j * rng.normal(size=G.shape)) / np.sqrt(2))
    frf = FRF(f, G)
    identify(frf, order=14)  # warm-up (imports, BLAS)
    times, times_sub = [], []
    for _ in range(3):
        t = time.perf_counter()
        identify(frf, order=14, refine=False)
        times_sub.append(time.perf_counter() - t)
        t = time.perf_counter()
        res = identify(frf, order=14)
        times.append(time.perf_counter() - t)
    t_sk = time.perf_counter()
    sk_fit(f, G, 14)
    t_sk = time.perf_counter() - t_sk
    print("speed: 14th-order 2x2 model from 2000 points (yong2009 + 1 % noise), best of 3")
    print(f"  subspace only          {min(times_sub):6.3f} s")
    print(f"  subspace + LM refine   {min(times):6.3f} s   (target < 2 s: {'PASS' if min(times) < 2 else 'FAIL'}),"
          f" fit xx {res.fit_percent['xx']:.2f} %")
    print(f"  SK peer, 30 iterations {t_sk:6.3f} s   (ratio SK / ours: {t_sk / min(times):.2f})")


def accuracy():
    stage = load("yong2009")
    cases = []
    f = np.arange(10, 10000, 2.44140625)
    cases.append(("exact FRF", FRF(f, stage.frf(f))))
    cases.append(("measured (paper settings)", frf_experiment(stage)))
    print("\naccuracy: our fit vs Sanathanan-Koerner on the same data (rel. error per channel; worst mode errors)")
    for name, frf in cases:
        for order in (16, 20):
            res = identify(frf, order=order)
            ours_fit, ours_rel = fit_metrics(res.modal.frf(2j * np.pi * frf.freq_hz / res.modal.w0), frf.G)
            ef, ez = mode_errors(stage, np.concatenate([res.modal.lam, np.conj(res.modal.lam)]) * res.modal.w0)
            # SK with a common denominator of degree order/2 has (up to) `order` states for a 2x2
            # with rank-one residues, and degree `order` for the same number of poles; try both.
            rows = [("ours (subspace+LM)", ours_rel, ef, ez)]
            for deg in (order // 2, order):
                poles, Gsk = sk_fit(frf.freq_hz, frf.G, deg)
                _, sk_rel = fit_metrics(Gsk, frf.G)
                sef, sez = mode_errors(stage, poles)
                rows.append((f"SK, denominator {deg}", sk_rel, sef, sez))
            print(f"  {name}, order {order}:")
            print(f"    {'method':24s} {'xx':>8s} {'xy':>8s} {'yx':>8s} {'yy':>8s}   {'max df/f':>9s} {'max dz/z':>9s}")
            for label, rel, a, b in rows:
                print(f"    {label:24s} " + " ".join(f"{rel[ab]:8.4f}" for ab in ("xx", "xy", "yx", "yy"))
                      + f"   {a:9.2e} {b:9.2e}")


# -- section 2: identify(order="auto"), new vs the code at d9c6143 ----------------------------------
OLD_REV = "d9c6143"
OLD_FILES = ("identify.py", "refine.py", "subspace.py", "modal.py")


def load_old(rev=OLD_REV):
    """Return the ``identify`` module of nanoscan.ident as it was at ``rev`` (from git), or None.

    The four modules of the fit are written into a scratch package with their imports of each
    other pointed at it; the FRF class is today's (the same class, so ``isinstance`` holds).
    """
    root = Path(__file__).resolve().parents[1]
    tmp = Path(tempfile.mkdtemp(prefix="bench_ident_old_"))
    pkg = tmp / "ident_old"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    for name in OLD_FILES:
        try:
            text = subprocess.run(["git", "-C", str(root), "show", f"{rev}:src/nanoscan/ident/{name}"],
                                  check=True, capture_output=True, text=True).stdout
        except (OSError, subprocess.CalledProcessError):
            return None
        for mod in OLD_FILES:
            text = text.replace(f"nanoscan.ident.{mod[:-3]} ", f"ident_old.{mod[:-3]} ")
        (pkg / name).write_text(text)
    sys.path.insert(0, str(tmp))
    return importlib.import_module("ident_old.identify")


def random_stage(seed, base):
    """Return yong2009's converters, amplifiers and sensors with random modes, lag and gain signs.

    First mode f1 uniform in [800 Hz, fs/10], damping log-uniform in [0.002, 0.05]; a
    near-degenerate X/Y pair (Y up to 3 % above X) whose mode shapes are rotated by 0.5-12 deg
    (the coupling mechanism of yong2009's preset); direct gains 0.5-3 V/V of either sign; 0-2
    further X/Y pairs at 1.6-3.5 f1 (gains 0.03-0.3, damping 0.005-0.05, cross gains up to
    0.03); sensor delay 0-3 samples, sensor low-pass 5-15 kHz; feed-through within +-0.2 V/V.
    """
    rng = np.random.default_rng(seed)
    fs = base.fs_hz
    f1 = rng.uniform(800.0, fs / 10)
    z1 = np.exp(rng.uniform(np.log(0.002), np.log(0.05)))
    th = np.radians(rng.uniform(0.5, 12.0))
    c, s = np.cos(th), np.sin(th)
    gx, gy = (rng.uniform(0.5, 3.0) * rng.choice([-1, 1]) for _ in range(2))
    modes = [dataclasses.replace(base.modes[0], name="x1", freq_hz=f1, damping=z1,
                                 gain=((gx * c * c, gy * s * c), (gx * s * c, gy * s * s))),
             dataclasses.replace(base.modes[1], name="y1", freq_hz=f1 * (1 + rng.uniform(0, 0.03)),
                                 damping=z1 * rng.uniform(0.8, 1.25),
                                 gain=((gx * s * s, -gy * s * c), (-gx * s * c, gy * c * c)))]
    for k in range(int(rng.integers(0, 3))):
        fk, zk = f1 * rng.uniform(1.6, 3.5), np.exp(rng.uniform(np.log(0.005), np.log(0.05)))
        hx, hy, cx = rng.uniform(0.03, 0.3), rng.uniform(0.03, 0.3), rng.uniform(-0.03, 0.03)
        modes.append(dataclasses.replace(base.modes[2], name=f"x{k + 2}", freq_hz=fk, damping=zk,
                                         gain=((-hx * np.sign(gx), 0.0), (cx, 0.0))))
        modes.append(dataclasses.replace(base.modes[3], name=f"y{k + 2}", freq_hz=fk * rng.uniform(0.97, 1.03),
                                         damping=zk, gain=((0.0, -cx), (0.0, hy * np.sign(gy)))))
    delay, lp = int(rng.integers(0, 4)) / fs, rng.uniform(5000.0, 15000.0)
    axes = {ax: dataclasses.replace(a, sensor=dataclasses.replace(a.sensor, delay_s=delay, lowpass_hz=lp))
            for ax, a in base.axes.items()}
    ft = ((rng.uniform(-0.2, 0.2), 0.0), (0.0, rng.uniform(-0.2, 0.2)))
    return dataclasses.replace(base, name=f"random{seed}", description="random (bench_ident)",
                               modes=tuple(modes), axes=axes, feedthrough=ft)


def _cpu(fn, repeat):
    """Return (best CPU seconds, best wall seconds, result) over ``repeat`` calls."""
    cpu, wall, out = [], [], None
    for _ in range(repeat):
        c, w = time.process_time(), time.perf_counter()
        out = fn()
        cpu.append(time.process_time() - c)
        wall.append(time.perf_counter() - w)
    return min(cpu), min(wall), out


def _summary(res):
    worst = max(res.rel_error.values())
    f1 = getattr(res, "first_resonance_hz", None) or {}
    if not f1:  # the old result has no first_resonance_hz: the reduction's choice
        red = reduce_to_design(res.model)
        f1 = {ax: red[ax].nanoscan_meta["freq_hz"] for ax in red}
    return res.order, worst, f1


def auto_speed(n_stages, repeat):
    old = load_old()
    base = load("yong2009")
    cases = [("yong2009", base)] + [(f"random{k}", random_stage(k, base)) for k in range(n_stages)]
    print(f"\nidentify(order='auto') on 4,092-point 2x2 FRFs (simulated paper experiment, seed 0), "
          f"CPU s best of {repeat} (old: code at {OLD_REV}{'' if old else ', UNAVAILABLE: needs git history'})")
    print(f"  {'stage':10s} {'weight':9s} {'K':>5s} {'new s':>6s} {'old s':>6s} {'ratio':>6s}  {'order':>9s}"
          f"  {'worst rel. err new/old':>22s}  {'f1 x, y [Hz] new (old)':>30s}")
    ratios, news = [], []
    for name, stage in cases:
        frf = frf_experiment(stage)
        for weight in ("none", "coherence"):
            t_new, _, rn = _cpu(lambda: identify(frf, weight=weight), repeat)
            on, en, fn = _summary(rn)
            news.append(t_new)
            if old is None:
                print(f"  {name:10s} {weight:9s} {frf.freq_hz.size:5d} {t_new:6.2f} {'-':>6s} {'-':>6s}  {on:9d}")
                continue
            t_old, _, ro = _cpu(lambda: old.identify(frf, weight=weight), max(1, repeat // 2))
            oo, eo, fo = _summary(ro)
            ratios.append(t_old / t_new)
            print(f"  {name:10s} {weight:9s} {frf.freq_hz.size:5d} {t_new:6.2f} {t_old:6.2f} {t_old / t_new:6.2f}"
                  f"  {on:4d}/{oo:<4d}  {en:10.5f} / {eo:<10.5f}  {fn['x']:7.1f}, {fn['y']:7.1f}"
                  f" ({fo['x']:7.1f}, {fo['y']:7.1f})")
    print(f"  new: median {np.median(news):.2f} s, worst {max(news):.2f} s (target <= 2 s: "
          f"{'PASS' if max(news) <= 2 else 'FAIL'})" + (f"; old / new: median {np.median(ratios):.2f}x" if ratios else ""))


# -- section 4: the whole command in a fresh interpreter, new vs the tree at 899df94 ------------------
OLD_TREE_REV = "899df94"


def old_tree(rev=OLD_TREE_REV):
    """Return the ``src`` directory of the source tree at ``rev`` (git archive, the compiled core
    copied in from today's tree), or None without git history."""
    root = Path(__file__).resolve().parents[1]
    tmp = Path(tempfile.mkdtemp(prefix="bench_ident_tree_"))
    try:
        tar = subprocess.run(["git", "-C", str(root), "archive", rev, "src"], check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(tmp)], input=tar, check=True, capture_output=True)
    except (OSError, subprocess.CalledProcessError):
        return None
    for so in Path(nanoscan.__file__).parent.glob("_core*"):
        shutil.copy2(so, tmp / "src" / "nanoscan" / so.name)
    return tmp / "src"


def command_cpu(src, args, repeat):
    """Return (best CPU seconds [user + sys], exit code) of ``python -m nanoscan ARGS`` with ``src`` first
    on the path, OPENBLAS_NUM_THREADS=1, best of ``repeat`` runs."""
    env = dict(os.environ, PYTHONPATH=str(src), OPENBLAS_NUM_THREADS="1")
    best, rc = float("inf"), 0
    for _ in range(repeat):
        out_dir = Path(args[args.index("--out") + 1]).parent if "--out" in args else None
        if out_dir is not None and out_dir.exists():
            shutil.rmtree(out_dir)
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        proc = subprocess.run([sys.executable, "-m", "nanoscan", *map(str, args)], env=env, capture_output=True)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        rc = rc or proc.returncode
        best = min(best, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime))
    return best, rc


def _numbers(doc, path=""):
    """Yield (path, value) of every leaf of a JSON document (the file's own source path left out)."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            if k != "source":
                yield from _numbers(v, f"{path}.{k}")
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _numbers(v, f"{path}[{i}]")
    else:
        yield path, doc


def _same_model(a: Path, b: Path) -> str:
    """'identical' if the two model files hold the same values (the source path aside), else the
    largest relative difference of their numbers (or that their structure differs)."""
    la, lb = list(_numbers(json.loads(a.read_text()))), list(_numbers(json.loads(b.read_text())))
    if la == lb:
        return "identical"
    if [p for p, _ in la] != [p for p, _ in lb]:
        return "DIFFERENT structure"
    rel = max((abs(x - y) / max(abs(x), abs(y), 1e-300) for (_, x), (_, y) in zip(la, lb)
               if isinstance(x, (int, float)) and isinstance(y, (int, float)) and x != y), default=0.0)
    return f"max relative difference {rel:.1e}"


def command_speed(n_stages, repeat):
    new_src = Path(nanoscan.__file__).resolve().parents[1]
    old_src = old_tree()
    work = Path(tempfile.mkdtemp(prefix="bench_ident_cmd_"))
    cases = [("yong2009", load("yong2009"))] + [(f"family{k}", family_stage(k)) for k in range(1, n_stages + 1)]
    print(f"\nthe whole command `python -m nanoscan identify FRF.csv --order auto --out DIR [--no-plots]`, "
          f"start-up included, CPU s (user + sys) best of {repeat}; old: the tree at {OLD_TREE_REV}"
          f"{'' if old_src else ' UNAVAILABLE (needs git history)'}")
    t_new, _ = command_cpu(new_src, ["identify", "--help"], repeat)
    t_old = command_cpu(old_src, ["identify", "--help"], repeat)[0] if old_src else float("nan")
    print(f"  start-up alone (identify --help): new {t_new:.2f} s, old {t_old:.2f} s, ratio {t_old / t_new:.2f}")
    print(f"  {'stage':10s} {'K':>5s} {'figures':>7s} {'new s':>6s} {'old s':>6s} {'ratio':>6s}  model.json")
    worst = {"no": 0.0, "yes": 0.0}
    for name, stage in cases:
        csv = work / f"{name}.csv"
        frf = frf_experiment(stage)
        write_frf_csv(csv, frf, comments=[f"{k}: {json.dumps(v)}" for k, v in frf.meta.items()])
        for figs in ("no", "yes"):
            extra = ["--no-plots"] if figs == "no" else []
            out_new, out_old = work / f"new_{name}_{figs}" / "model.json", work / f"old_{name}_{figs}" / "model.json"
            tn, rcn = command_cpu(new_src, ["identify", csv, "--order", "auto", "--out", out_new, *extra], repeat)
            worst[figs] = max(worst[figs], tn)
            if old_src is None:
                print(f"  {name:10s} {frf.freq_hz.size:5d} {figs:>7s} {tn:6.2f} {'-':>6s} {'-':>6s}")
                continue
            to, rco = command_cpu(old_src, ["identify", csv, "--order", "auto", "--out", out_old, *extra], repeat)
            same = _same_model(out_new, out_old) if rcn == 0 and rco == 0 else f"exit codes {rcn} / {rco}"
            print(f"  {name:10s} {frf.freq_hz.size:5d} {figs:>7s} {tn:6.2f} {to:6.2f} {to / tn:6.2f}  {same}")
    print(f"  new, worst: {worst['no']:.2f} s without figures (target <= 2 s: "
          f"{'PASS' if worst['no'] <= 2 else 'FAIL'}), {worst['yes']:.2f} s with them")
    shutil.rmtree(work, ignore_errors=True)
    if old_src is not None:
        shutil.rmtree(old_src.parent, ignore_errors=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stages", type=int, default=6, help="random stages besides yong2009 (default 6)")
    ap.add_argument("--repeat", type=int, default=3, help="timing repeats, best taken (default 3)")
    ap.add_argument("--only", choices=("speed", "auto", "accuracy", "command"), default=None)
    args = ap.parse_args(argv)
    if args.only in (None, "speed"):
        speed()
    if args.only in (None, "auto"):
        auto_speed(args.stages, args.repeat)
    if args.only in (None, "accuracy"):
        accuracy()
    if args.only in (None, "command"):
        command_speed(min(args.stages, 2) if args.only is None else args.stages, args.repeat)


if __name__ == "__main__":
    main()
