"""Our H-infinity synthesis side by side with python-control's hinfsyn (slycot SB10AD).

Same generalized plants (the paper's X axis, Eq. 2 + W_bpx + W_p, with the loop delay), unscaled
(seconds, rad/s as built) and scaled (s = w0 p, states balanced), over a sweep of W_u and of the
integrator shift eps. For each: gamma reported, the closed-loop H-inf norm of the controller it
returned (computed independently, Bruinsma-Steinbuch), and the time. Ours must never report a gamma
its controller does not achieve, and must match SB10AD's gamma within 1 % wherever SB10AD's own
result checks out. Then the wall time of ``design_stage("yong2009")`` (both axes, target < 5 s).

Run: ``.venv/bin/python benchmarks/bench_hinf.py`` (slycot is not in the project venv: the
SB10AD columns then say so), or with slycot: ``PYTHONPATH=src /tmp/tv/bin/python benchmarks/bench_hinf.py``.
"""
from __future__ import annotations

import sys
import time

import numpy as np


def _scaled(P, w0):
    import control as ct

    from nanoscan.design.synth import balance_states

    A, B, C, D = (np.asarray(M, float) for M in (P.A, P.B, P.C, P.D))
    A, B = A / w0, B / w0
    t = balance_states(A, B, C)
    A = A * (1 / t)[:, None] * t[None, :]
    return ct.ss(A, B / t[:, None], C * t[None, :], D)


def _unscale(K, w0):
    import control as ct

    return ct.ss(np.asarray(K.A) * w0, np.asarray(K.B) * w0, K.C, K.D)


def main() -> int:
    import control as ct

    from nanoscan import paper
    from nanoscan.design import hinf_norm, lft_lower, paper_weights
    from nanoscan.design.plant import axis_plant
    from nanoscan.design.synth import hinfsyn
    from nanoscan.design.stage_design import design_stage

    try:
        import slycot  # noqa: F401
        have_slycot = True
    except ImportError:
        have_slycot = False
        print("SB10AD columns skipped: slycot is not installed in this environment (GPL-2, optional extra); run with "
              "PYTHONPATH=src /tmp/tv/bin/python benchmarks/bench_hinf.py for the side-by-side comparison")

    hdr = (f"{'W_u':>8} {'eps':>6} {'plant':>8} | {'ours gamma':>10} {'(optimum)':>10} {'achieved':>10} {'t [s]':>6} | "
           f"{'SB10AD gamma':>12} {'achieved':>10} {'t [s]':>6} | verdict")
    print(hdr)
    print("-" * len(hdr))
    bad_ours = 0
    mismatches = 0
    compared = 0
    for eps in (1.0, 10.0):
        for wu in (1e-4, 3e-4, 1e-3, 1e-2):
            gp = axis_plant(paper.gxx(), paper_weights("x", wu), integrator="shift", eps_rad_s=eps, delay_s=37.5e-6)
            P = gp.P
            w0 = float(np.max(np.abs(np.linalg.eigvals(P.A))))
            t0 = time.perf_counter()
            ours = hinfsyn(P, 1, 1)
            t_ours = time.perf_counter() - t0
            n_ours = hinf_norm(lft_lower(P, ours.controller))[0]
            ok_ours = abs(n_ours / ours.gamma - 1) <= 0.01
            bad_ours += not ok_ours
            for label, Pp, back in (("unscaled", P, lambda K: K), ("scaled", _scaled(P, w0), lambda K: _unscale(K, w0))):
                sb = "n/a"
                if have_slycot:
                    t0 = time.perf_counter()
                    try:
                        K, _, gam, _ = ct.hinfsyn(Pp, 1, 1)
                        t_sb = time.perf_counter() - t0
                        Kp = back(K)
                        # Closed loop of the returned controller on the original plant.
                        n_sb = hinf_norm(lft_lower(P, Kp))[0]
                        sb_ok = np.isfinite(n_sb) and abs(n_sb / gam - 1) < 0.01
                        verdict = "SB10AD checks out" if sb_ok else "SB10AD result does NOT check out"
                        if sb_ok:
                            compared += 1
                            if abs(ours.gamma / gam - 1) > 0.01:
                                mismatches += 1
                                verdict += "; gamma MISMATCH"
                            else:
                                verdict += "; gammas agree (1 %)"
                        sb = f"{gam:12.5g} {n_sb:10.5g} {t_sb:6.3f}"
                    except Exception as exc:  # SB10AD refuses some plants outright
                        sb = f"{'failed':>12} {'':>10} {'':>6}"
                        verdict = f"SB10AD error: {str(exc).splitlines()[0][:60]}"
                else:
                    sb = f"{'n/a':>12} {'':>10} {'':>6}"
                    verdict = "ours " + ("achieves its gamma" if ok_ours else "DOES NOT achieve its gamma")
                print(f"{wu:8.0e} {eps:6.1f} {label:>8} | {ours.gamma:10.5g} {ours.gamma_opt:10.5g} {n_ours:10.5g} "
                      f"{t_ours:6.3f} | {sb} | {verdict}")
    print()
    print(f"ours: {'never' if bad_ours == 0 else f'{bad_ours} times'} reported a gamma its controller does not achieve")
    if have_slycot:
        print(f"gamma vs SB10AD where SB10AD checks out: {compared - mismatches}/{compared} agree within 1 %")

    # Random plants with a general D11 (some open-loop unstable), as in tests/test_design_synth.py.
    rng = np.random.default_rng(1)
    n_rand, ours_ok, sb_ok, agree = 30, 0, 0, 0
    t_o = t_s = 0.0
    for _ in range(n_rand):
        n = int(rng.integers(2, 7))
        A = rng.standard_normal((n, n))
        A -= (np.max(np.linalg.eigvals(A).real) + rng.uniform(-0.5, 0.5)) * np.eye(n)
        B, C = rng.standard_normal((n, 3)), rng.standard_normal((3, n))
        D = np.zeros((3, 3))
        D[:2, :2] = 0.3 * rng.standard_normal((2, 2))
        D[0, 2] = 0.2 * rng.standard_normal()
        D[1, 2] = D[2, 1] = 1.0
        P = ct.ss(A, B, C, D)
        t0 = time.perf_counter()
        o = hinfsyn(P, 1, 1)
        t_o += time.perf_counter() - t0
        ours_ok += abs(hinf_norm(lft_lower(P, o.controller))[0] / o.gamma - 1) < 0.01
        if have_slycot:
            t0 = time.perf_counter()
            try:
                K, _, gam, _ = ct.hinfsyn(P, 1, 1)
            except Exception:
                continue
            t_s += time.perf_counter() - t0
            if abs(hinf_norm(lft_lower(P, K))[0] / gam - 1) < 0.01:
                sb_ok += 1
                agree += abs(o.gamma_opt / gam - 1) < 0.01
    print(f"random plants ({n_rand}, general D11): ours achieves its gamma in {ours_ok}/{n_rand} "
          f"({1e3 * t_o / n_rand:.0f} ms each)" + (f"; SB10AD checks out in {sb_ok}/{n_rand} ({1e3 * t_s / n_rand:.0f} ms "
                                                   f"each), gammas agree within 1 % in {agree}/{sb_ok}" if have_slycot else ""))
    bad_ours += n_rand - ours_ok
    mismatches += sb_ok - agree

    design_stage("yong2009", wu=3e-4)          # warm up imports and caches
    t0 = time.perf_counter()
    design_stage("yong2009", wu=3e-4)
    t_fixed = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = design_stage("yong2009")
    t_rule = time.perf_counter() - t0
    print(f"design_stage('yong2009'), both axes, verified: {t_fixed:.2f} s with W_u given, {t_rule:.2f} s with the W_u "
          f"rule (target < 5 s); gamma x {res.axes['x']['gamma']:.4g}, y {res.axes['y']['gamma']:.4g}")
    return 0 if bad_ours == 0 and mismatches == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
