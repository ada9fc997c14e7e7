"""D-G-K iteration over the 2x2 loop: a robust controller for a box of stage variations (mu synthesis).

``dk_design(stage, box)`` returns a 2x2 controller (one MIMO design over both axes, so the
cross-coupling paths are in the uncertain loop) for the box of ``parse_dk_box`` (the ``--robust``
syntax of ``nanoscan.robust.design.parse_box`` plus ``unmodelled=RHO`` and ``disk=DB``).

The generalized plant (:func:`dk_plant`): the uncertain plant of ``nanoscan.robust.lft`` (w -> z
the uncertainty channels: f1 as a repeated real scalar, the gains as real scalars, unmodelled
dynamics, the disk and extra delay as complex scalars), behind the loop's delays (computation + half a
sample of hold on u, the sensors' transport delays on v, as 2nd-order Pade approximants) and the
integrators (shifted to -eps, put back exactly afterwards), with the performance channels of
``nanoscan.design.baselines.hinf_mimo``: W_p e and W_u u over r and the band-pass-shaped
coupling disturbance W_bp n, both axes (the weights of the nominal 2x2 design), scaled by
1/``perf_scale``.

The iteration (robust performance: the uncertainty channels and the performance block together):

- **D-G step.** On a frequency grid the closed loop M(jw) = F_l(P, K) from [w; d] to [z; z_p] gets
  the certified D-G bound of ``nanoscan.robust.mu_dg`` (Fan, Tits & Doyle 1991): D > 0 diagonal
  (one scalar per channel: a subset of the scalings allowed for the repeated f1 block, so still an
  upper bound), G real diagonal on the real channels, one D for the full complex performance
  block (normalised to 1). With S = D^(1/2), Gh = S^-1 G S^-1 / beta the bound at level beta is
  sigma_max((S M S^-1 / beta - j Gh) (I + Gh^2)^(-1/2)) <= 1 (Young, Newlin & Doyle 1995).
- **Scalings.** Per channel, rational scalings valid at every frequency (``nanoscan.robust.scalings``:
  a stable minimum-phase S_i of order ``d_order`` for D, and for G an odd rational g(w) realised as
  H_i = D/Q, Gamma_i = N/Q with Q a Hurwitz spectral factor), optimised for the smallest peak of
  the previous controller's scaled norm over the grid and 20 points below and above it, from the
  per-frequency optimum. At exact scalings that norm is 1; it is recorded per iteration
  (``fitted_norm_of_previous``).
- **K step.** ``nanoscan.design.synth.hinfsyn`` on the scaled plant. The G term makes the real
  parameters count as real (a D-only scaling treats them as complex: a complex +-30 % on a mode of
  damping 0.01 puts its pole in the right half plane, so D-K alone has mu ~ r / zeta >> 1 for any K).

Because the scalings are valid, the scaled plant's H-infinity norm gamma <= 1 certifies the
robust-performance bound beta on the design model at all frequencies, and the previous controller
is feasible for the K step at its scaled norm: gamma of each K step is about 1.00-1.05 here.

It stops when the peak of the bound (on the design model) has not fallen by 1 % or is below 1, or
after ``max_iterations``. Each iteration's controller is made (integrators back, balanced
truncation, Tustin) and *verified*: the D-G bound of ``nanoscan.robust.mu.mu_bound`` over the box
on the exact sampled loop's emulation (f1 and gains) and the discrete closed loop's spectral radius
at every vertex; the best verified one is kept; a K step that fails, or a bound that grows, stops
the iteration with the reason recorded (``DkResult.stopped``).
"""
from __future__ import annotations

import dataclasses
import itertools
import math
import time
from dataclasses import dataclass, field

import control as ct
import numpy as np
from scipy.optimize import least_squares

import scipy.linalg as sla

from nanoscan import progress
from nanoscan.design.discretize import discretize
from nanoscan.design.plant import default_eps, pade_ss
from nanoscan.design.reduce import balanced_truncation
from nanoscan.design.slycot_free import as_ss
from nanoscan.design.stage_design import design_stage
from nanoscan.design.synth import hinfsyn
from nanoscan.errors import ConfigError, DesignError
from nanoscan.formats import jsonable
from nanoscan.formats.controller_json import Controller
from nanoscan.robust.design import parse_box, verify_box
from nanoscan.robust.lft import DISK_MAX_DB, UNMODELLED_MAX, uncertain_lft
from nanoscan.robust.margins import disk_margins, frequency_grid, sensitivities
from nanoscan.robust.mu import mu_bound
from nanoscan.robust.mu_dg import dg_bound
from nanoscan.robust.scalings import optimise_scalings
from nanoscan.robust.vary import first_modes, vary_stage
from nanoscan.sim.loop import chain, controller_ss, spectral_radius

#: the largest D order whatever the grid
MAX_D_ORDER = 8
#: the D order of ``design --method dk`` unless --d-order: on yong2009 f1 +-30 % orders 1, 2, 3 kept 278.8,
#: 286.6, 287.3 Hz (mu 1.003, 1.015, 1.015) at 40-42 s CPU each
DEFAULT_D_ORDER = 2
#: the performance scale raised by these factors when the box already has an unmodelled term and x 1 fails
PERF_SCALE_UP = (1.5,)
#: the attempt that trades a guaranteed box's room (mu < 1) for bandwidth: performance x 2, coupling weight x 0.3
#: (``_search``; yong2009 f1 +-10 %: x 2 alone 270.7 Hz, x 0.3 alone 281.3 Hz, both 327.6 Hz)
SLACK_PERF = 0.5
SLACK_BP = 0.3
#: the unmodelled-dynamics block (relative error at high frequency) added when the first attempt fails the box
MARGIN_UNMODELLED = 0.3
#: grid points per fitted coefficient (a fit of order n has 2n + 1)
POINTS_PER_COEFFICIENT = 5


def parse_dk_box(text: str) -> dict:
    """Return the box of ``--robust`` text for ``--method dk``: ``parse_box`` plus ``unmodelled=RHO``, ``disk=DB``.

    ``unmodelled=RHO`` (one number, RHO in (0, 1]: the relative error of the unmodelled dynamics
    above the first resonance, RHO/10 at DC; ``nanoscan.robust.lft``) is stored as ``(0, RHO)``.
    ``disk=DB`` (DB in (0, 20]: the multiloop disk gain margin at the plant input, as an exact
    complex block of the LFT) is stored as ``disk_margin_db: (0, DB)``.

    Raises
    ------
    ConfigError
        One line naming the bad item.
    """

    terms = {"unmodelled": ("unmodelled", "RHO", UNMODELLED_MAX, "the relative error", ""),
             "disk": ("disk_margin_db", "DB", DISK_MAX_DB, "the gain margin", " dB")}
    rest, box = [], {}
    for item in (t.strip() for t in str(text).split(",") if t.strip()):
        name, _, value = item.partition("=")
        if name.strip() not in terms:
            rest.append(item)
            continue
        key, sym, top, what, unit = terms[name.strip()]
        try:
            x = float(value)
        except ValueError:
            raise ConfigError(f"--robust {item!r}: must be {name.strip()}={sym}, {sym} a number in (0, {top:g}]") from None
        if not (math.isfinite(x) and 0.0 < x <= top):
            raise ConfigError(f"--robust {name.strip()}: {what} must be in (0, {top:g}]{unit}; got {value.strip()}")
        if key in box:
            raise ConfigError(f"--robust {item!r}: {name.strip()} is given twice; give each parameter once")
        box[key] = (0.0, x)
    if rest:
        box = {**parse_box(",".join(rest)), **box}
    if not box:
        raise ConfigError("--robust: give at least one NAME=LOW:HIGH")
    return box


def parametric_box(box: dict) -> dict:
    """Return ``box`` without its complex-only terms (``unmodelled``, ``disk_margin_db``): what a varied stage can be."""
    return {k: v for k, v in box.items() if k not in ("unmodelled", "disk_margin_db")}


# ---------------------------------------------------------------------------------------------
# small state-space helpers (numpy; (A, B, C, D) tuples)

def _ss(sys) -> tuple:
    s = as_ss(sys)
    return tuple(np.atleast_2d(np.asarray(M, dtype=float)) for M in (s.A, s.B, s.C, s.D))


def _append(*systems) -> tuple:
    """Return the block-diagonal (A, B, C, D) of ``systems`` (inputs and outputs stacked)."""

    A = sla.block_diag(*[s[0] for s in systems])
    B = sla.block_diag(*[s[1] for s in systems])
    C = sla.block_diag(*[s[2] for s in systems])
    D = sla.block_diag(*[s[3] for s in systems])
    n = sum(s[0].shape[0] for s in systems)
    return (A.reshape(n, n), B.reshape(n, D.shape[1]), C.reshape(D.shape[0], n), D)


def _series(first, second) -> tuple:
    """Return ``second`` after ``first`` (y = second(first(u)))."""
    A1, B1, C1, D1 = first
    A2, B2, C2, D2 = second
    n1, n2 = A1.shape[0], A2.shape[0]
    A = np.block([[A1, np.zeros((n1, n2))], [B2 @ C1, A2]])
    return A, np.vstack([B1, B2 @ D1]), np.hstack([D2 @ C1, C2]), D2 @ D1


def _parallel(a, b) -> tuple:
    """Return a + b (same inputs and outputs)."""
    A = np.block([[a[0], np.zeros((a[0].shape[0], b[0].shape[0]))], [np.zeros((b[0].shape[0], a[0].shape[0])), b[0]]])
    return A, np.vstack([a[1], b[1]]), np.hstack([a[2], b[2]]), a[3] + b[3]


def _response(sys, w) -> np.ndarray:
    """Return the (n, p, m) response of a continuous (A, B, C, D) at s = j w."""
    A, B, C, D = sys
    n = A.shape[0]
    if n == 0:
        return np.broadcast_to(D.astype(complex), (len(w),) + D.shape).copy()
    lam, V = np.linalg.eig(A)
    if np.linalg.cond(V) < 1e8:
        Bt, Ct = np.linalg.solve(V, B), C @ V
        return np.einsum("pk,nk,km->npm", Ct, 1.0 / (1j * np.asarray(w)[:, None] - lam[None, :]), Bt) + D[None]
    return np.array([C @ np.linalg.solve(1j * wi * np.eye(n) - A, B) + D for wi in w])


# ---------------------------------------------------------------------------------------------
# the generalized plant

@dataclass(frozen=True)
class DkPlant:
    """The D-K generalized plant: inputs [w (nw), r_x, r_y, n_x, n_y, u_x, u_y], outputs [z (nw), z1x, z1y, z2x, z2y, e_x, e_y]."""

    sys: tuple               # (A, B, C, D), continuous
    nw: int
    real: np.ndarray         # (nw,) bool: real channels
    blocks: tuple            # the LFT's blocks
    eps_rad_s: float
    perf_scale: float


def dk_plant(stage, box: dict, weights_x, weights_y, *, perf_scale: float = 1.0, pade_order: int = 2,
             bp_scale: float = 1.0) -> DkPlant:
    """Return the :class:`DkPlant` of ``stage`` over ``box`` with the weights of both axes (module docstring)."""
    lft = uncertain_lft(stage, box)
    nw = lft.nw
    w_names = [f"w{i}" for i in range(nw)]
    z_names = [f"z{i}" for i in range(nw)]
    unc = ct.ss(lft.A, lft.B, lft.C, lft.D, inputs=w_names + ["up_x", "up_y"], outputs=z_names + ["vr_x", "vr_y"])
    eps = default_eps(weights_x)
    delay_in = (stage.converters.computation_delay_samples + 0.5) / stage.fs_hz
    blocks = [unc]
    for i, (ax, W) in enumerate((("x", weights_x), ("y", weights_y))):
        wp = as_ss(W.w_p)
        blocks += [
            ct.ss([[-eps]], [[1.0]], [[1.0]], [[0.0]], inputs=[f"u_{ax}"], outputs=[f"ui_{ax}"]),
            ct.ss(pade_ss(delay_in, pade_order), inputs=[f"ui_{ax}"], outputs=[f"up_{ax}"]),
            ct.ss(pade_ss(float(lft.delay_s[i]), pade_order), inputs=[f"vr_{ax}"], outputs=[f"v_{ax}"]),
            ct.ss(wp.A, wp.B, wp.C / perf_scale, wp.D / perf_scale, inputs=[f"e_{ax}"], outputs=[f"z1{ax}"]),
            ct.ss(bp_scale * as_ss(W.w_bp), inputs=[f"n_{ax}"], outputs=[f"d_{ax}"]),
            ct.ss([], [], [], [[W.w_u / perf_scale]], inputs=[f"u_{ax}"], outputs=[f"z2{ax}"]),
            ct.summing_junction(inputs=[f"r_{ax}", f"-v_{ax}", f"-d_{ax}"], output=f"e_{ax}"),
        ]
    ins = w_names + ["r_x", "r_y", "n_x", "n_y", "u_x", "u_y"]
    outs = z_names + ["z1x", "z1y", "z2x", "z2y", "e_x", "e_y"]
    sys = ct.interconnect(blocks, inplist=ins, outlist=outs, check_unused=False)
    real = np.concatenate([np.full(b.size, b.kind == "real") for b in lft.blocks]) if nw else np.zeros(0, bool)
    return DkPlant(sys=_ss(sys), nw=nw, real=real, blocks=lft.blocks, eps_rad_s=eps, perf_scale=float(perf_scale))


def closed_loop_response(plant: DkPlant, K, w) -> np.ndarray:
    """Return M(jw) (n, nw + 4, nw + 4): [w; r; n] -> [z; z1; z2] with u = K e (continuous K, (A, B, C, D))."""
    P = _response(plant.sys, w)
    Kf = _response(K, w)
    m = plant.nw + 4
    P11, P12, P21, P22 = P[:, :m, :m], P[:, :m, m:], P[:, m:, :m], P[:, m:, m:]
    X = np.linalg.solve(np.eye(2)[None] - Kf @ P22, Kf @ P21)       # u = (I - K P22)^-1 K P21 [w; d]
    return P11 + P12 @ X


# ---------------------------------------------------------------------------------------------
# D-G step and the fits

def max_d_order(n_grid: int) -> int:
    """Return the largest D order a grid of ``n_grid`` points supports (5 points per coefficient, at most 8)."""
    return int(max(0, min(MAX_D_ORDER, (n_grid // POINTS_PER_COEFFICIENT - 1) // 2)))


def check_d_order(d_order, n_grid: int) -> int:
    """Return ``d_order`` or raise ``ConfigError`` naming the grid's limit."""
    top = max_d_order(n_grid)
    if isinstance(d_order, bool) or not isinstance(d_order, (int, np.integer)) or not 0 <= d_order <= top:
        raise ConfigError(f"--d-order must be an integer in [0, {top}] for the {n_grid}-point frequency grid "
                          f"({POINTS_PER_COEFFICIENT} points per coefficient of a 2n+1-coefficient fit); got {d_order!r}")
    return int(d_order)


def dg_scalings(M: np.ndarray, real: np.ndarray, nw: int) -> tuple:
    """Return (beta, d, g) per frequency of M (n, k, k): the certified D-G bound, d and g normalised to the performance block's d."""
    n, k = M.shape[0], M.shape[1]
    groups = np.concatenate([np.arange(nw), np.full(k - nw, nw)])
    is_real = np.concatenate([real, np.zeros(k - nw, bool)])
    beta, d, g = np.empty(n), np.ones((n, k)), np.zeros((n, k))
    prev = None
    for i in range(n):
        r = dg_bound(M[i], groups=groups, real=is_real, start=prev, rel_tol=1e-3)
        prev = r
        beta[i] = r.beta
        d[i], g[i] = r.d / r.d[-1], r.g / r.d[-1]
    return beta, d, g


def fit_magnitude(w: np.ndarray, mag: np.ndarray, order: int) -> tuple:
    """Return (logk, zeros, poles) of the stable minimum-phase k prod (s/z + 1)/(s/p + 1) fitting |F(jw)| = ``mag``.

    Least squares on log|F| over the grid (each point equal weight, the grid log-spaced), zeros
    and poles real and positive within [w_min / 10, w_max * 10].
    """
    y = np.log(np.clip(mag, 1e-12, 1e12))
    if order == 0:
        return float(np.mean(y)), np.zeros(0), np.zeros(0)
    lo, hi = math.log(w.min() / 10), math.log(w.max() * 10)
    c0 = np.linspace(math.log(w.min()), math.log(w.max()), order + 2)[1:-1]
    x0 = np.concatenate([[np.mean(y)], c0 - 0.05, c0 + 0.05])

    def res(x):
        z, p = np.exp(x[1:1 + order]), np.exp(x[1 + order:])
        m = x[0] + 0.5 * np.sum(np.log1p((w[:, None] / z) ** 2) - np.log1p((w[:, None] / p) ** 2), axis=1)
        return m - y

    bl = np.concatenate([[-np.inf], np.full(2 * order, lo)])
    bh = np.concatenate([[np.inf], np.full(2 * order, hi)])
    sol = least_squares(res, x0, bounds=(bl, bh), method="trf", max_nfev=200 * (2 * order + 1))
    return float(sol.x[0]), np.exp(sol.x[1:1 + order]), np.exp(sol.x[1 + order:])


def scaled_norm(M: np.ndarray, sc: "Scalings", w: np.ndarray) -> np.ndarray:
    """Return sigma_max of the scaled closed loop per frequency: (S M R / beta + Gamma) with the fitted responses (the oracle of the K step's norm)."""
    nw = len(sc.s)
    k = M.shape[1]
    so, ri, gd = np.ones((w.size, k), complex), np.ones((w.size, k), complex), np.zeros((w.size, k), complex)
    for i in range(nw):
        so[:, i] = _response(sc.s[i], w)[:, 0, 0]
        ri[:, i] = _response(sc.r[i], w)[:, 0, 0]
        gd[:, i] = _response(sc.gamma[i], w)[:, 0, 0]
    N = so[:, :, None] * M * ri[:, None, :] / sc.beta
    N[:, np.arange(k), np.arange(k)] += gd
    return np.linalg.svd(N, compute_uv=False)[:, 0]


@dataclass(frozen=True)
class Scalings:
    """The scalings of every uncertainty channel: S_i (output), R_i (input), Gamma_i (direct), each (A, B, C, D)."""

    s: tuple
    r: tuple
    gamma: tuple
    beta: float
    channels: tuple = ()     # the ``scalings.ChannelScaling`` they realise (empty for ``unit``)

    @property
    def nstates(self) -> int:
        """Return the states the scalings add to the plant."""
        return sum(x[0].shape[0] for part in (self.s, self.r, self.gamma) for x in part)


def fit_scalings(M: np.ndarray, w: np.ndarray, beta: np.ndarray, d: np.ndarray, g: np.ndarray, real: np.ndarray,
                 order: int, extra: tuple = (), start: "Scalings | None" = None) -> tuple:
    """Return (Scalings, peak): rational D-G scalings valid at every frequency (``nanoscan.robust.scalings``), optimised
    for the smallest peak over ``w`` of the scaled closed loop M (n, k, k) at level beta.max(), from the per-frequency
    optimum (beta, d, g) of :func:`dg_scalings`; ``peak`` is that scaled norm (1 if the rational scalings reach the
    per-frequency optimum at its peak); ``extra`` = (w, M) adds frequencies to the peak, ``start`` the previous
    iteration's scalings as a second start (``optimise_scalings``)."""
    channels, peak = optimise_scalings(M, w, beta, d, g, real, order, fit_magnitude, extra=extra,
                                       start=start.channels if start is not None and start.channels else None)
    parts = [ch.state_space() for ch in channels]
    return Scalings(tuple(p[0] for p in parts), tuple(p[1] for p in parts), tuple(p[2] for p in parts),
                    float(beta.max()), channels), peak


def scaled_plant(plant: DkPlant, sc: Scalings) -> tuple:
    """Return (A, B, C, D) of the scaled plant: [w~; d; u] -> [z~; z_p / beta; e] (module docstring)."""
    eye = lambda k, v=1.0: (np.zeros((0, 0)), np.zeros((0, k)), np.zeros((k, 0)), v * np.eye(k))  # noqa: E731
    b = sc.beta
    inp = _append(*sc.r, eye(6))
    out = _append(*[(S[0], S[1], S[2] / b, S[3] / b) for S in sc.s], eye(4, 1.0 / b), eye(2))
    direct = _append(*sc.gamma, eye(6, 0.0))
    return _parallel(_series(_series(inp, plant.sys), out), direct)


def k_step(plant: DkPlant, sc: Scalings, gamma_tol: float = 2e-3):
    """Return the ``hinfsyn`` result on the scaled plant (2 measurements, 2 controls)."""

    A, B, C, D = scaled_plant(plant, sc)
    return hinfsyn(ct.ss(A, B, C, D), 2, 2, gamma_tol=gamma_tol)


def outer_grid(w: np.ndarray, n: int = 10) -> np.ndarray:
    """Return ``n`` points from w.min() / 1000 up to w.min() and ``n`` from w.max() up to 30 w.max() [rad/s], ends excluded."""
    return np.concatenate([np.geomspace(w.min() / 1000, w.min(), n + 1)[:-1], np.geomspace(w.max(), 30 * w.max(), n + 1)[1:]])


def dk_grid(stage, box: dict) -> np.ndarray:
    """Return the D-step grid of ``dk_design`` [rad/s]: 40 log-spaced points and 30 across the first modes' range."""
    return design_grid(stage, box, n_log=40, n_band=30)


def design_grid(stage, box: dict, n_log: int = 90, n_band: int = 60) -> np.ndarray:
    """Return the D-step grid [rad/s]: ``n_log`` log-spaced points 10 Hz .. 0.45 fs and ``n_band`` across the first modes' range."""

    f1 = [m.freq_hz for m in stage.modes if m.name in first_modes(stage)] or [0.1 * stage.fs_hz]
    lo, hi = box.get("f1_scale", (1.0, 1.0))
    band = np.linspace(0.85 * lo * min(f1), min(1.15 * hi * max(f1), 0.45 * stage.fs_hz), n_band)
    f = np.unique(np.concatenate([np.geomspace(10.0, 0.45 * stage.fs_hz, n_log), band]))
    return 2 * np.pi * f


# ---------------------------------------------------------------------------------------------
# controllers, verification, the iteration

def check_open_loop(stage, box: dict) -> None:
    """Raise ``ConfigError`` if the open-loop chain is unstable at a vertex of ``box`` (D-K needs a stable plant)."""

    box = parametric_box(box)
    names = list(box)
    for corner in itertools.product(*(box[n] for n in names)):
        values = dict(zip(names, corner))
        re = float(np.max(np.linalg.eigvals(chain(vary_stage(stage, **values)).A).real))
        if not re < 0:
            raise ConfigError(f"--robust: the open-loop plant at {values} is unstable (a pole at Re s = {re:.3g} >= 0); "
                              "D-K iteration here needs a stable plant over the whole box")


def make_controller(Kh, fs_hz: float, *, rtol: float = 1e-4):
    """Return the discrete 2x2 ``Controller``: integrators put back (u = (1/s) K_h e), balanced truncation to ``rtol``, Tustin."""

    integ = ct.ss(np.zeros((2, 2)), np.eye(2), np.eye(2), np.zeros((2, 2)))
    full = ct.ss(*Kh)
    try:                                       # K_h is stable: its balanced truncation, then the exact 1/s
        with np.errstate(all="ignore"):
            red = balanced_truncation(full, rtol=rtol).model
    except (ValueError, np.linalg.LinAlgError, DesignError):
        red = full                             # the gramians of a badly scaled K_h overflowed: keep it whole
    K = ct.series(red, integ)
    Kd = discretize(K, fs_hz, prewarp_hz=None)
    return Controller(fs_hz=float(fs_hz), xy=Kd, meta={"method": "dk", "controller_order": int(Kd.nstates),
                                                         "reduced_from": int(full.nstates) + 2})


def mu_ranges(box: dict) -> tuple:
    """Return (f1_range, gain_range) of ``mu_bound``: the half-widths about the nominal that cover ``box``."""
    lo, hi = box.get("f1_scale", (1.0, 1.0))
    rf = max(1.0 - lo, hi - 1.0)
    rg = max([max(1.0 - box[g][0], box[g][1] - 1.0) for g in ("gain_x_scale", "gain_y_scale") if g in box] or [0.0])
    return rf, rg


def vertex_radii(stage, ctrl, box: dict) -> list:
    """Return [(values, spectral radius)] of the discrete closed loop at every vertex of ``box``."""

    K = controller_ss(ctrl)
    box = parametric_box(box)
    names = list(box)
    return [(dict(zip(names, c)), spectral_radius(vary_stage(stage, **dict(zip(names, c))), K))
            for c in itertools.product(*(box[n] for n in names))]


def random_radii(stage, ctrl, box: dict, n: int = 200, seed: int = 0) -> np.ndarray:
    """Return the spectral radius at ``n`` points drawn uniformly inside ``box`` (``numpy.random.default_rng(seed)``)."""

    K = controller_ss(ctrl)
    box = parametric_box(box)
    rng = np.random.default_rng(seed)
    out = np.empty(n)
    for i in range(n):
        values = {k: float(rng.uniform(*v)) for k, v in box.items()}
        out[i] = spectral_radius(vary_stage(stage, **values), K)
    return out


def s_bandwidth_hz(stage, ctrl, n: int = 1500) -> float:
    """Return the smaller axis |S| -3 dB bandwidth [Hz] of the discrete 2x2 loop on ``stage`` (output sensitivity diagonal)."""

    f = frequency_grid(stage.fs_hz, n)
    S = sensitivities(stage, ctrl, f)["output"]
    out = []
    for i in range(2):
        db = 20 * np.log10(np.abs(S[:, i, i]))
        k = int(np.argmax(db >= -3.0))
        if db[k] < -3.0 or k == 0:
            out.append(math.nan)
            continue
        t = (-3.0 - db[k - 1]) / (db[k] - db[k - 1])
        out.append(float(np.exp(np.log(f[k - 1]) + t * (np.log(f[k]) - np.log(f[k - 1])))))
    return float(min(out))


@dataclass(frozen=True)
class DkResult:
    """The D-K design: the controller kept, the iteration's history and the checks over the box."""

    controller: object
    history: list                 # one dict per iteration (module docstring)
    best_iteration: int
    stopped: str                  # why the iteration ended
    box: dict
    mu: object                    # MuResult of the kept controller over the box (f1 and gains), or None
    vertices: list                # per vertex: values, spectral radius, disk margin [dB]
    intervals: dict               # parameter -> Interval (bisection)
    random_points: dict           # n, seed, max spectral radius, unstable count
    bandwidth_hz: float
    nominal_bandwidth_hz: float
    passed: bool
    why: str
    profile_s: dict = field(default_factory=dict)   # CPU seconds per step
    cpu_s: float = 0.0
    attempts: list = field(default_factory=list)     # per attempt: performance and W_bp scales, unmodelled, kept iteration, passed, mu, bandwidth
    start: str = "hinf-mimo"                         # the nominal design the iteration started from

    def record(self) -> dict:
        """Return ``meta["robust"]`` of the controller file."""
        return jsonable({
            "method": "dk", "box": {k: list(v) for k, v in self.box.items()},
            "dk": {"history": self.history, "best_iteration": self.best_iteration, "stopped": self.stopped,
                   "profile_cpu_s": self.profile_s, "cpu_s": self.cpu_s, "attempts": self.attempts,
                   "start": self.start},
            "mu": self.mu.to_dict() if self.mu is not None else None,
            "vertices": self.vertices, "random_points": self.random_points,
            "intervals": {k: {"low": v.low, "high": v.high, "text": v.text()} for k, v in self.intervals.items()},
            "s_bandwidth_hz": self.bandwidth_hz, "nominal_s_bandwidth_hz": self.nominal_bandwidth_hz,
            "bandwidth_ratio": self.bandwidth_hz / self.nominal_bandwidth_hz, "passed": self.passed, "why": self.why})


class _Clock:
    """CPU seconds per named step."""

    def __init__(self):
        self.s: dict = {}

    def add(self, name: str, t0: float) -> None:
        self.s[name] = self.s.get(name, 0.0) + time.process_time() - t0


def _verify_iteration(stage, box: dict, Kh, clock: _Clock) -> dict:
    """Return the controller of K_h and its checks: vertex radii, the verified mu peak over the box, the bandwidth."""

    t0 = time.process_time()
    ctrl = make_controller(Kh, stage.fs_hz)
    clock.add("reduce + discretize", t0)
    t0 = time.process_time()
    radii = vertex_radii(stage, ctrl, box)
    clock.add("vertex spectral radii", t0)
    rf, rg = mu_ranges(box)
    mu = None
    t0 = time.process_time()
    if max(radii, key=lambda r: r[1])[1] < 1 and (rf > 0 or rg > 0):
        mu = mu_bound(stage, ctrl, f1_range=rf, gain_range=rg)
    clock.add("mu bound over the box (verification)", t0)
    t0 = time.process_time()
    disk = worst_vertex_disk_db(stage, ctrl, box) if max(r for _, r in radii) < 1 else -math.inf
    clock.add("vertex disk margins", t0)
    return {"controller": ctrl, "radii": radii, "mu": mu, "bandwidth_hz": s_bandwidth_hz(stage, ctrl),
            "max_vertex_radius": max(r for _, r in radii), "disk_db": disk}


def worst_vertex_disk_db(stage, ctrl, box: dict) -> float:
    """Return the smallest multiloop disk gain margin [dB] at the plant input over the vertices of ``box`` (800-point grid)."""

    f = frequency_grid(stage.fs_hz, 800)
    box = parametric_box(box)
    names = list(box)
    return min(disk_margins(vary_stage(stage, **dict(zip(names, c))), ctrl, freq_hz=f)["input"]["multiloop"].gain_db
               for c in itertools.product(*(box[n] for n in names)))


def _d_step(plant: DkPlant, Kh, w, d_order, clock: _Clock, previous: "Scalings | None" = None) -> tuple:
    """Return (beta peak, Scalings, fitted norm of K_h at them): the D-G step and its fits on the design model."""
    t0 = time.process_time()
    M = closed_loop_response(plant, Kh, w)
    beta, d, g = dg_scalings(M, plant.real, plant.nw)
    clock.add("D-G bound on the grid", t0)
    t0 = time.process_time()
    we = outer_grid(w)
    sc, fitted = fit_scalings(M, w, beta, d, g, plant.real, d_order, extra=(we, closed_loop_response(plant, Kh, we)),
                              start=previous)
    clock.add("fits", t0)
    return float(beta.max()), sc, fitted, float(w[int(np.argmax(beta))] / (2 * np.pi))


def _entry(i, gamma, beta, peak_hz, fitted, v, d_order, sc_states) -> dict:
    mu = v["mu"]
    return {"iteration": i, "gamma": gamma, "mu_peak": beta, "mu_peak_hz": peak_hz, "d_order": d_order,
            "fitted_norm_of_previous": fitted, "scaling_states": sc_states,
            "verified_mu_peak": None if mu is None else mu.peak, "max_vertex_radius": v["max_vertex_radius"],
            "vertices_stable": bool(v["max_vertex_radius"] < 1), "worst_vertex_disk_margin_db": v["disk_db"],
            "s_bandwidth_hz": v["bandwidth_hz"]}


def _iterate(stage, box, plant: DkPlant, K0, w, d_order: int, max_iterations: int, clock: _Clock):
    """Return (checks, history, stopped): the D-K iteration from K0 (module docstring)."""
    Kh, gamma, best, sc = K0, math.nan, math.inf, None
    checks, history = [], []
    stopped = f"{max_iterations} iterations (the limit)"
    with progress.task("D-K iteration", total=max_iterations + 1, unit="iterations") as t:
        for i in range(max_iterations + 1):
            v = _verify_iteration(stage, box, Kh, clock)
            try:
                beta, sc, fitted, hz = _d_step(plant, Kh, w, d_order, clock, previous=sc)
            except DesignError as exc:
                if not checks:
                    raise
                stopped = f"the D step of iteration {i} failed: {str(exc)[:160]}"
                break
            checks.append(v)
            history.append(_entry(i, gamma, beta, hz, fitted, v, d_order, sc.nstates))
            t.advance()
            if beta < 1:
                stopped = f"the mu bound (design model) is below 1 at iteration {i}"
                break
            if beta > 1.05 * best:
                stopped = (f"diverged at iteration {i}: the mu bound grew from {best:.4g} to {beta:.4g} (the fitted "
                           f"scalings give the previous controller a scaled norm of {fitted:.3g}, not 1)")
                break
            if beta > 0.99 * best:
                stopped = f"the peak mu bound stopped falling at iteration {i} ({beta:.4g} after {best:.4g})"
                break
            best = beta
            if i == max_iterations:
                break
            t0 = time.process_time()
            try:
                syn = k_step(plant, sc)
            except DesignError as exc:
                stopped = f"the K step of iteration {i + 1} failed: {str(exc)[:160]}"
                break
            finally:
                clock.add("K step (hinfsyn)", t0)
            Kh, gamma = _ss(syn.controller), float(syn.gamma)
    return checks, history, stopped


def _pick(checks: list, min_disk_margin_db: float) -> int:
    """Return the index of the controller kept (stable at every vertex with the disk margin: mu < 1 first, then the
    widest bandwidth; none with the margin: the lowest mu among the vertex-stable; none stable: the smallest radius)."""
    ok = [i for i, c in enumerate(checks) if c["max_vertex_radius"] < 1]
    if not ok:
        return min(range(len(checks)), key=lambda i: checks[i]["max_vertex_radius"])
    mu = lambda i: checks[i]["mu"].peak if checks[i]["mu"] is not None else math.inf  # noqa: E731
    margin = [i for i in ok if checks[i]["disk_db"] >= min_disk_margin_db]
    if margin:
        below = [i for i in margin if mu(i) < 1]
        return max(below or margin, key=lambda i: checks[i]["bandwidth_hz"])
    return min(ok, key=mu)


def _final_checks(stage, box, ctrl, min_disk_margin_db, n_random, seed, clock: _Clock) -> tuple:
    """Return (passed, why, vertices, intervals, random_points) of the kept controller."""

    t0 = time.process_time()
    par = parametric_box(box)
    ok, why, vertices, intervals = verify_box(stage, ctrl, par, min_disk_margin_db=min_disk_margin_db)
    clock.add("vertex disk margins + bisected intervals", t0)
    t0 = time.process_time()
    radii = random_radii(stage, ctrl, par, n_random, seed)
    clock.add(f"{n_random} random interior points", t0)
    rp = {"n": int(n_random), "seed": int(seed), "max_spectral_radius": float(radii.max()),
          "unstable": int(np.count_nonzero(radii >= 1))}
    if ok and rp["unstable"]:
        ok, why = False, f"{rp['unstable']} of {n_random} random interior points unstable (seed {seed})"
    return ok, why, vertices, intervals, rp


@dataclass(frozen=True)
class NominalStart:
    """Where the iteration starts: the weights, K_h (e -> u before the integrators), gamma, the controller file."""

    weights: dict
    Kh: tuple
    gamma: float
    controller: object
    kind: str                    # "hinf-mimo" or "per-axis hinf"


def nominal_start(stage, weights: str) -> NominalStart:
    """Return the nominal 2x2 design (``hinf-mimo``); where it fails, the per-axis H-infinity design side by side.

    (Family stages 0 and 2 of the front: hinf-mimo failed, a NaN in a balanced truncation and no W_u
    with a stable 2x2 loop; the per-axis designs of the same weights start the iteration there.)
    """
    try:
        res = design_stage(stage, weights=weights, method="hinf-mimo")
        md = res.designs["xy"]
        return NominalStart(res.weights, _ss(md.synthesis.controller), float(md.gamma), res.controller, "hinf-mimo")
    except (DesignError, ValueError) as first:
        try:
            res = design_stage(stage, weights=weights)
        except (DesignError, ValueError) as exc:
            raise DesignError(f"--method dk: no nominal design (weights {weights}) starts the iteration: hinf-mimo: "
                              f"{' '.join(str(first).split())[:120]}; per axis: {' '.join(str(exc).split())[:120]}") from exc
    parts = [_ss(res.designs[ax].synthesis.controller) for ax in ("x", "y")]
    return NominalStart(res.weights, _append(*parts), float(max(res.designs[ax].gamma for ax in ("x", "y"))),
                        res.controller, "per-axis hinf")


def _attempt(stage, box, nominal, ps, w, d_order, max_iterations, min_disk_margin_db, n_random, seed, clock,
             bp_scale=1.0):
    """Return (checks, history, stopped, kept index, final checks) of one D-K iteration at performance scale ``ps``."""
    plant = dk_plant(stage, box, nominal.weights["x"], nominal.weights["y"], perf_scale=ps, bp_scale=bp_scale)
    checks, history, stopped = _iterate(stage, box, plant, nominal.Kh, w, d_order, max_iterations, clock)
    k = _pick(checks, min_disk_margin_db)
    final = _final_checks(stage, box, checks[k]["controller"], min_disk_margin_db, n_random, seed, clock)
    return checks, history, stopped, k, final


def _mu_below_one(a) -> bool:
    mu = a[0][a[3]]["mu"]
    return a[4][0] and mu is not None and mu.peak < 1


def _search(run, gamma0: float, perf_scale, box: dict):
    """Return (best attempt, attempts, box of the best): x 1 of the nominal gamma on ``box``, then the fallbacks.

    When the kept controller fails the box (on yong2009 f1 +-30 % it missed the 3 dB disk margin:
    2.06 dB), the disk margin is put into the iteration as an unmodelled-dynamics block
    (``unmodelled=MARGIN_UNMODELLED``: a complex multiplicative input error, which is what a disk
    margin tolerates) if the box has none, else the performance scale is raised x 1.5 (``PERF_SCALE_UP``).
    The first passing attempt is kept, else the last.

    Where that attempt meets the box with mu < 1 (a guarantee with room to spare) and the
    performance scale is the default, the room is traded for bandwidth: one more attempt with the
    performance channels x 1/``SLACK_PERF`` and the coupling-disturbance weight x ``SLACK_BP``,
    kept if it also meets the box with mu < 1 and has the wider bandwidth. (On yong2009 f1 +-10 %:
    254.4 Hz, mu 0.43 -> 327.6 Hz, mu 0.67. The coupling channel is what the uncertainty inflates:
    it sets the robust-performance peak, 6.5 at 2698 Hz on the +-30 % box against 0.57 for
    robust stability alone there, and costs bandwidth to reject a coupling disturbance robustly.)
    """
    plan = [(gamma0 if perf_scale is None else perf_scale, box)]
    if "unmodelled" not in box:
        plan.append((plan[0][0], {**box, "unmodelled": (0.0, MARGIN_UNMODELLED)}))
    else:
        plan += [(plan[0][0] * f, box) for f in PERF_SCALE_UP]
    attempts, a = [], None

    def attempt(ps, bx, bp):
        r = run(ps, bx, bp)
        mu = r[0][r[3]]["mu"]
        attempts.append({"perf_scale": ps, "bp_scale": bp, "unmodelled": bx.get("unmodelled", (0, None))[1],
                         "best_iteration": r[3], "passed": r[4][0], "why": r[4][1],
                         "s_bandwidth_hz": r[0][r[3]]["bandwidth_hz"], "mu": None if mu is None else mu.peak})
        return r

    for ps, bx in plan:
        a = attempt(ps, bx, 1.0)
        if a[4][0]:
            if perf_scale is None and _mu_below_one(a):
                b = attempt(ps * SLACK_PERF, bx, SLACK_BP)
                if _mu_below_one(b) and b[0][b[3]]["bandwidth_hz"] > a[0][a[3]]["bandwidth_hz"]:
                    return b, attempts, bx
            return a, attempts, bx
    return a, attempts, bx


def _largest_met(res: "DkResult") -> str:
    """Return what the kept controller does meet, in one clause (the intervals and mu's guaranteed box scale)."""
    parts = [iv.text() for iv in res.intervals.values()]
    if res.mu is not None:
        parts.append(f"mu {res.mu.peak:.3g} guarantees the box scaled by {res.mu.guaranteed_box_scale:.3g}")
    return "; ".join(parts) if parts else "nothing checked"


def dk_design(stage, box: dict, *, weights: str = "paper", d_order: int = DEFAULT_D_ORDER, max_iterations: int = 4,
              perf_scale: float | None = None, min_disk_margin_db: float = 3.0,
              n_random: int = 200, seed: int = 0, require: bool = True, bp_scale: float = 1.0) -> DkResult:
    """Return the :class:`DkResult` of the D-G-K iteration over ``box`` (module docstring).

    Parameters
    ----------
    stage : nanoscan.stage.Stage
        The exact stage.
    box : dict
        ``{parameter: (low, high)}`` (:func:`parse_dk_box`).
    weights : str
        Weights of the nominal 2x2 design (``design_stage(..., method="hinf-mimo")``) whose
        controller starts the iteration and whose W_p, W_bp, W_u are the performance channels.
    d_order : int
        Order of each fitted scaling (:func:`check_d_order`).
    max_iterations : int
        K steps at most.
    perf_scale : float, optional
        The performance channels are divided by it. Default: the nominal 2x2 design's gamma (the
        nominal performance alone is then about 1 in the robust-performance bound). When the kept
        controller fails the box, :func:`_search` adds an unmodelled block (or raises the scale).
    min_disk_margin_db : float
        Multiloop disk gain margin required at every vertex.
    n_random, seed : int
        Interior points checked by the spectral radius (``numpy.random.default_rng(seed)``).
    require : bool
        Raise ``DesignError`` when the kept controller fails the box (default); False returns it.
    bp_scale : float
        Scale of the coupling-disturbance weight W_bp in the performance channels (1: the nominal
        design's). On yong2009 f1 +-30 % that channel sets the robust-performance peak (6.5 at
        2698 Hz against 0.57 for robust stability alone there).

    Raises
    ------
    ConfigError
        A D order too high for the grid, an unstable open-loop plant in the box, a bad term.
    DesignError
        ``require`` and no controller of the iteration meets the box: names what the best one meets.
    """

    t_all, clock = time.process_time(), _Clock()
    w = dk_grid(stage, box)
    d_order = check_d_order(d_order, w.size)
    check_open_loop(stage, box)
    t0 = time.process_time()
    nominal = nominal_start(stage, weights)
    clock.add("nominal 2x2 design", t0)
    run = lambda ps, bx, bp: _attempt(stage, bx, nominal, ps, w, d_order, max_iterations,  # noqa: E731
                                      min_disk_margin_db, n_random, seed, clock, bp_scale * bp)
    best, attempts, used = _search(run, nominal.gamma, perf_scale, box)
    checks, history, stopped, k, final = best
    ctrl = checks[k]["controller"]
    passed, why, vertices, intervals, rp = final
    res = DkResult(controller=ctrl, history=history, best_iteration=k, stopped=stopped, box=dict(used),
                   mu=checks[k]["mu"], vertices=vertices, intervals=intervals, random_points=rp,
                   bandwidth_hz=checks[k]["bandwidth_hz"], nominal_bandwidth_hz=s_bandwidth_hz(stage, nominal.controller),
                   passed=passed, why=why, profile_s=dict(clock.s), cpu_s=time.process_time() - t_all,
                   attempts=attempts, start=nominal.kind)
    meta = {**ctrl.meta, "stage": stage.name, "weights": weights, "x": {"s_bandwidth_hz": res.bandwidth_hz},
            "y": {"s_bandwidth_hz": res.bandwidth_hz}, "robust": res.record()}
    res = dataclasses.replace(res, controller=dataclasses.replace(ctrl, meta=meta))
    if require and not passed:
        raise DesignError(f"--method dk: no controller of the iteration meets the box ({why}); the best "
                          f"(iteration {k}) meets: {_largest_met(res)}")
    return res


def history_table(res: DkResult) -> str:
    """Return the iteration history as a text table."""
    lines = [f"{'iter':>4s} {'gamma':>8s} {'mu (model)':>10s} {'at [Hz]':>8s} {'mu (box)':>9s} {'max |z|':>8s} "
             f"{'|S| bw [Hz]':>11s} {'D order':>7s}"]
    for e in res.history:
        vm = e["verified_mu_peak"]
        lines.append(f"{e['iteration']:4d} {e['gamma']:8.4g} {e['mu_peak']:10.4g} {e['mu_peak_hz']:8.0f} "
                     f"{(f'{vm:.4g}' if vm is not None else '-'):>9s} {e['max_vertex_radius']:8.5f} "
                     f"{e['s_bandwidth_hz']:11.1f} {e['d_order']:7d}")
    lines.append(f"kept iteration {res.best_iteration}; stopped: {res.stopped}")
    return "\n".join(lines)


__all__ = ["DkPlant", "DkResult", "Scalings", "check_d_order", "closed_loop_response", "dg_scalings", "dk_design",
           "dk_grid", "dk_plant", "fit_magnitude", "fit_scalings", "history_table", "k_step", "make_controller",
           "max_d_order", "parse_dk_box", "random_radii", "s_bandwidth_hz", "scaled_norm", "scaled_plant",
           "vertex_radii"]
