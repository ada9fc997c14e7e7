"""Speed of the closed-loop simulator (nanoscan.sim, C core) side by side with scipy.signal.dlsim.

Prints, for one run on this machine:
  1. yong2009, closed loop with an 8-state SISO controller per axis, all effects on, a
     256-line raster at 100 Hz (102,400 samples): time of the C core (ns_sim_run) and of the
     whole simulate() call, and the real-time factor (target: <= 5 ms, >= 500x real time);
  2. the linear-only case (all effects off) against scipy.signal.dlsim of the same closed loop
     (target: >= 50x faster);
  3. the cost per sample [ns] for stages of 2, 6, 12 and 24 modes;
  4. the set-up (``stage_coefficients``: decoupled blocks, FRF check, exact ZOH) for 100 to
     10,000 modes, against python-control's ``c2d`` of the stage's dense continuous model
     (the straightforward exact discretization, O(n^3)) where that finishes in a few seconds.
Times are the best of several repeats in thread CPU time (the machine may be shared).

    .venv/bin/python benchmarks/bench_sim.py
"""
from __future__ import annotations

import dataclasses
import math
import time

import control as ct
import numpy as np
import scipy.signal as sig

import nanoscan.stage as stage_mod
from nanoscan import _core
from nanoscan.sim import EFFECTS, simulate
from nanoscan.sim import core as sim_core
from nanoscan.sim.coeffs import stage_coefficients
from nanoscan.stage.model import Mode

OFF = {k: False for k in EFFECTS}


def controller_8(dt: float, gain: float):
    """An 8-state SISO controller: integrator, a notch at the first mode, five low-passes.

    Built as a series connection of first/second-order state-space sections (a realization
    a designer would export), not as one high-order transfer function.
    """
    secs = [ct.ss(ct.tf([gain, 0], [1, -1], dt))]                       # integrator (1 state)
    w = 2 * math.pi * 2690.0
    secs.append(ct.ss(ct.c2d(ct.tf([1, 2 * 0.02 * w, w * w], [1, 2 * 0.5 * w, w * w]), dt, "tustin")))  # notch (2)
    for f in (900.0, 1500.0, 2500.0, 4000.0, 6000.0):                    # low-passes (5 states)
        p = math.exp(-2 * math.pi * f * dt)
        secs.append(ct.ss(ct.tf([1 - p, 0], [1, -p], dt)))
    K = secs[0]
    for s_ in secs[1:]:
        K = ct.series(K, s_)
    assert K.nstates == 8, K.nstates
    return K


def raster(st, lines: int = 256, rate_hz: float = 100.0, range_m: float = 9e-6):
    """X: triangle at rate_hz (one line = one period, trace and retrace); Y: a staircase, one
    step per line.

    Both from 0 (the stage at rest at its bias) to range_m, so the scan starts where it is."""
    n = int(round(lines / rate_hz * st.fs_hz))                  # 256 lines at 100 Hz: 2.56 s
    t = np.arange(n) / st.fs_hz
    ph = (t * rate_hz) % 1.0
    x = range_m * (1 - np.abs(2 * ph - 1))
    y = np.floor(t * rate_hz) / lines * range_m
    return np.c_[x, y]


def best(f, repeat: int = 7):
    """Best of `repeat` runs, in thread CPU time (robust to being descheduled on a shared
    machine; the C core releases the GIL but runs on the calling thread)."""
    ts = []
    for _ in range(repeat):
        t0 = time.thread_time()
        f()
        ts.append(time.thread_time() - t0)
    return min(ts)


def core_call(st, ref, K, effects, seed=0):
    """The exact _core.sim_run call simulate() makes, with arguments built once."""
    eff = sim_core._effects(effects)
    co = stage_coefficients(st)
    cfg = co.cfg_dict()
    ctrl = sim_core._controller(K, st.dt_s)
    sg = np.array([st.sensor_gain("x"), st.sensor_gain("y")])
    r_v = np.ascontiguousarray(ref / sg)
    n = ref.shape[0]
    out = [np.empty((n, 2)) for _ in range(3)]
    flags = sim_core._flags(eff)
    for o in out:
        o.fill(0.0)                                          # touch the pages once
    return lambda: _core.sim_run(cfg, ctrl, r_v, None, *out, n, seed, flags), ctrl


def closed_loop_ss(st, Kx, Ky, delay: bool):
    dt = st.dt_s
    G = ct.c2d(st.linear(pade_order=0), dt, method="zoh")
    d = [round(st.axes[a].sensor.delay_s / dt) for a in ("x", "y")]
    zinv = lambda k: ct.ss(ct.tf([1.0], [1.0] + [0.0] * k, dt))
    Gd = ct.series(G, ct.append(zinv(d[0]), zinv(d[1])))
    K = ct.append(Kx, Ky)
    if delay:
        K = ct.series(K, ct.append(zinv(1), zinv(1)))
    Ak, Bk, Ck, Dk = K.A, K.B, K.C, K.D
    Ag, Bg, Cg = Gd.A, Gd.B, Gd.C                          # Gd is strictly proper
    A = np.block([[Ak, -Bk @ Cg], [Bg @ Ck, Ag - Bg @ Dk @ Cg]])
    B = np.vstack([Bk, Bg @ Dk])
    C = np.block([[Ck, -Dk @ Cg], [np.zeros((2, Ak.shape[0])), Cg]])
    D = np.vstack([Dk, np.zeros((2, 2))])
    return ct.ss(A, B, C, D, dt)                           # outputs u_x, u_y, v_x, v_y


def stage_with_modes(st, n_modes: int):
    """yong2009 with n_modes modes (half per input), log-spaced 2.7-9 kHz, 1 % damping."""
    modes = []
    per = n_modes // 2
    for ax in ("x", "y"):
        for i, f in enumerate(np.geomspace(2700.0, 9000.0, per)):
            g = 2.0 / (i + 1) * (1 if ax == "x" else -1)
            b = "xy".index(ax)
            col = (g, 0.1 * g) if ax == "x" else (0.1 * g, g)   # modal gains into (v_x, v_y) from input ax
            gain = tuple(tuple(col[a] if bb == b else 0.0 for bb in range(2)) for a in range(2))
            modes.append(Mode(name=f"{ax}{i}", freq_hz=float(f), damping=0.01, gain=gain))
    return dataclasses.replace(st, modes=tuple(modes), name=f"modes{n_modes}")


def stage_random_modes(st, n_modes: int, seed: int = 0):
    """yong2009 with n_modes random modes (2-19 kHz, 0.5-5 % damping, inputs alternating)."""
    rng = np.random.default_rng(seed)
    modes = []
    for i in range(n_modes):
        b = i % 2
        g = rng.uniform(0.01, 0.1) * rng.choice([-1.0, 1.0])
        col = [0.0, 0.0]
        col[b], col[1 - b] = g, 0.1 * g
        gain = tuple(tuple(col[a] if bb == b else 0.0 for bb in range(2)) for a in range(2))
        modes.append(Mode(name=f"m{i}", freq_hz=float(rng.uniform(2e3, 19e3)), damping=float(rng.uniform(0.005, 0.05)),
                          gain=gain))
    return dataclasses.replace(st, modes=tuple(modes), name=f"random{n_modes}")


def setup_table(st):
    print("set-up vs stage modes (stage_coefficients; peer: control.c2d of stage.linear(pade_order=0), dense):")
    print("  modes  states  set-up [s]  c2d peer [s]  ratio")
    for m in (100, 300, 1000, 10000):
        sm = stage_random_modes(st, m)
        t = best(lambda: stage_coefficients(sm), 3 if m < 10000 else 1)
        n_states = stage_coefficients(sm).n_states
        if m <= 300:
            G = sm.linear(pade_order=0)
            tp = best(lambda: ct.c2d(G, sm.dt_s, method="zoh"), 1)
            print(f"  {m:5d}  {n_states:6d}  {t:10.3f}  {tp:12.3f}  {tp / t:5.1f}x")
        else:
            print(f"  {m:5d}  {n_states:6d}  {t:10.3f}  {'(skipped)':>12s}")


def main():
    st = stage_mod.load("yong2009")
    dt = st.dt_s
    ref = raster(st)
    n = ref.shape[0]
    K = {"x": controller_8(dt, 0.004), "y": controller_8(dt, -0.004)}
    res = simulate(st, ref, K)                               # sanity: it tracks, nothing diverges
    err = ref - res.position
    print(f"yong2009 closed loop, 8-state SISO controller per axis, {n} samples "
          f"(256-line raster at 100 Hz, {n / st.fs_hz:.2f} s), controller form: {sim_core._controller(K, dt)[0][0]}")
    print(f"  sanity: RMS error X {np.sqrt(np.mean(err[:, 0] ** 2)) * 1e9:.0f} nm (a ~40 Hz loop on a 100 Hz triangle), "
          f"Y {np.sqrt(np.mean(err[:, 1] ** 2)) * 1e9:.1f} nm; saturated samples {res.saturated_samples.tolist()}")

    run_all, _ = core_call(st, ref, K, None)
    t_core = best(run_all, 15)
    t_py = best(lambda: simulate(st, ref, K), 7)
    print(f"  all effects on : C core {t_core * 1e3:7.2f} ms = {t_core / n * 1e9:6.1f} ns/sample "
          f"= {n / st.fs_hz / t_core:6.0f}x real time   (target <= 5 ms, >= 500x)")
    print(f"                   simulate() {t_py * 1e3:7.2f} ms (with validation and result arrays)")

    run_lin, _ = core_call(st, ref, K, OFF)
    t_lin = best(run_lin, 15)
    t_lin_py = best(lambda: simulate(st, ref, K, effects=OFF), 7)
    cl = closed_loop_ss(st, K["x"], K["y"], delay=False)
    r_v = ref / np.array([st.sensor_gain("x"), st.sensor_gain("y")])
    t_dlsim = best(lambda: sig.dlsim((cl.A, cl.B, cl.C, cl.D, dt), r_v), 3)
    _, y, _ = sig.dlsim((cl.A, cl.B, cl.C, cl.D, dt), r_v)
    lin = simulate(st, ref, K, effects=OFF)
    dev = np.max(np.abs(lin.measured_v - y[:, 2:])) / np.max(np.abs(y[:, 2:]))
    print(f"  linear only    : C core {t_lin * 1e3:7.2f} ms, simulate() {t_lin_py * 1e3:7.2f} ms, "
          f"scipy.signal.dlsim ({cl.nstates} states) {t_dlsim * 1e3:8.1f} ms")
    print(f"                   ratio dlsim / simulate() = {t_dlsim / t_lin_py:6.0f}x, dlsim / C core = "
          f"{t_dlsim / t_lin:6.0f}x   (target >= 50x); max relative deviation {dev:.1e}")

    print("cost per sample vs stage modes (closed loop, 8-state controllers; ns/sample, C core):")
    print("  modes  states  linear-only  all-effects")
    for m in (2, 6, 12, 24):
        sm = stage_with_modes(st, m)
        co = stage_coefficients(sm)
        f_lin, _ = core_call(sm, ref, K, OFF)
        f_all, _ = core_call(sm, ref, K, None)
        print(f"  {m:5d}  {co.n_states:6d}  {best(f_lin, 15) / n * 1e9:11.1f}  {best(f_all, 15) / n * 1e9:11.1f}")
    setup_table(st)


if __name__ == "__main__":
    main()
