"""Identification benchmark: speed, and accuracy side by side with an independent fit.

1. Speed: a 14th-order 2x2 model from 2,000 frequency points (target < 2 s for the subspace
   fit plus the LM refinement).
2. Accuracy: our subspace + LM fit against a Sanathanan-Koerner (SK) iteration written here
   (common-denominator 2x2 rational fit, linearized least squares re-weighted by the previous
   denominator; Sanathanan & Koerner, IEEE TAC 8(1), 1963), on the same data: the exact
   yong2009 FRF and the simulated measurement at the paper's settings. Printed side by side:
   the relative error per channel and the worst resonance frequency / damping error against
   the stage's known modes.

Run: .venv/bin/python benchmarks/bench_ident.py
"""
from __future__ import annotations

import time

import numpy as np

from nanoscan.ident import FRF, frf_experiment, identify
from nanoscan.ident.identify import fit_metrics
from nanoscan.stage import load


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


if __name__ == "__main__":
    speed()
    accuracy()
