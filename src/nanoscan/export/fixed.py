"""Fixed-point realization of a controller (``--arith q31|q15``): the integer reference step.

The controller takes and gives integer converter codes: ``E_j = R_j - V_j`` (reference and
ADC reading of axis j, 16-bit codes, so ``|E_j| <= 65535``) and ``U_j`` (a DAC code). Its
structure is the modal delta-form realization of ``nanoscan.export.realize`` (one block per
real pole or pole pair, the integrator and the slow poles in their own anti-windup blocks),
with every state ``x_i`` stored as an integer ``X_i = x_i / q_i`` on its own power-of-two LSB
``q_i``. One sample, all in integers (int64 accumulators, coefficients of ``coef_bits``,
states of ``state_bits``)::

    E_j   = R_j - V_j
    Y_j   = rnd(sum_i C'_ji X_i + sum_k D'_jk E_k, g_j)           output rows
    U_j   = min(max(Y_j, Umin_j), Umax_j);  dir_j = +1 / -1 / 0     saturation
    dX_i  = rnd(sum_k A'_ik X_k + sum_j B'_ij E_j, f_i)            a state row (not anti-windup)
    OWN_i = rnd(sum_k A'_ik X_k, f_i);  IN_i = rnd(sum_j B'_ij E_j, f_i)   an anti-windup row
    DU_bj = sum_{i in b} C'_ji IN_i                                the block's push on output j
    dX_i  = OWN_i if the block is held else OWN_i + IN_i
            (held: some j with dir_j > 0 and DU_bj > 0, or dir_j < 0 and DU_bj < 0)
    X_i   = min(max(X_i + dX_i, -XM), XM)  anti-windup states, XM = 2^(state_bits - 1) - 1
    X_i   = X_i + dX_i                     every other state (proven within +-XM: no clamp)

``rnd(a, f) = floor((a + 2^(f-1)) / 2^f)`` for f > 0, ``a`` for f = 0: round to nearest,
ties toward +infinity. It is the only rounding, identical in this module, the generated C
(``nanoscan.export.qformat``) and the Verilog (``nanoscan.export.hdl``).

Scaling (no overflow for any input within the converters' range): each state's bound is the
l1 norm of its impulse response from E (times 65535) plus the l1 norm from the rounding of
every row (1/2 LSB, 1 LSB for a split anti-windup row), both computed on the quantized
coefficients; ``q_i`` is the smallest power of two that puts the bound within XM. Each row's
shift is the largest that keeps every coefficient within ``coef_bits`` and the sum of the
absolute values of its products within 2^62, so no partial sum can leave int64. Integrators
have no finite l1 norm: their state range is set to drive the output over INTEGRATOR_SPAN
times the output range, and the state clamp is their stated saturation.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from nanoscan.errors import ArgumentError, DesignError, LookupNameError
from nanoscan.export.exporter import output_limits
from nanoscan.export.realize import realize
from nanoscan.stage import load as load_stage

#: Full scale of the controller's input |R - V| [codes] for 16-bit converters.
GUARD_BITS = 4          # a one-code error must move every state by 2^GUARD_BITS LSB within 4 samples
INTEGRATOR_SPAN = 4.0   # an integrator's state range drives the output over 4x its range
ACC_LIMIT = 2 ** 62     # bound on the sum of |products| of one row (int64, room for the rounding half)


@dataclass(frozen=True)
class Arith:
    """Word lengths of one fixed-point arithmetic: coefficients and states [bits]; int64 accumulators."""

    name: str
    coef_bits: int
    state_bits: int
    acc_bits: int = 64

    @property
    def state_max(self) -> int:
        return 2 ** (self.state_bits - 1) - 1

    @property
    def coef_max(self) -> int:
        return 2 ** (self.coef_bits - 1) - 1


ARITHS = {"q31": Arith("q31", 32, 32), "q15": Arith("q15", 16, 16)}


@dataclass(frozen=True)
class Node:
    """One integer row: ``value = rnd(sum coef * operand, shift)``.

    ``kind``: "y" (output j), "dx" (state increment), "own"/"in" (the two halves of an
    anti-windup row), "du" (an anti-windup block's push on output j, no rounding). Operands
    are ("e", j), ("x", i) or ("in", i). ``bound`` is the proven bound of ``|value|``.
    """

    name: str
    kind: str
    index: int
    terms: tuple
    shift: int
    bound: int
    block: int = -1


@dataclass(frozen=True)
class FixedRealization:
    """The integer controller: its rows, state LSBs, limits, and the figures of its scaling."""

    arith: Arith
    fs_hz: float
    n: int
    nodes: tuple                 # phase A (y, dx, own, in) then phase B (du)
    state_lsb: tuple             # q_i [V-equivalent state units per LSB]
    state_bound: tuple           # proven |X_i| bound [LSB] (XM for integrators: the clamp)
    integrator: tuple            # True: state i has no finite l1 norm (clamped)
    aw_blocks: tuple             # (states, (du node of output 0, of output 1)) per anti-windup block
    u_min_code: tuple
    u_max_code: tuple
    lsb_in_v: float
    lsb_out_v: float
    e_max: int
    real: object = None
    needs: tuple = ()            # (node name, bits it needs) per state
    shortfall: tuple = ()        # the needs above state_bits (a non-strict build)
    meta: dict = field(default_factory=dict)

    @property
    def headroom_bits(self) -> tuple:
        """Bits between each state's proven bound and its word (0 for a clamped integrator)."""
        xm = self.arith.state_max
        return tuple(math.log2(xm / max(b, 1)) for b in self.state_bound)

    def node(self, name: str) -> Node:
        for nd in self.nodes:
            if nd.name == name:
                return nd
        raise LookupNameError(name)


def rnd(a: int, f: int) -> int:
    """Return ``floor((a + 2^(f-1)) / 2^f)`` (f > 0) or ``a`` (f = 0): nearest, ties toward +inf."""
    return (a + (1 << (f - 1))) >> f if f > 0 else a


def _l1_rows(A: np.ndarray, B: np.ndarray, tol: float = 1e-12, kmax: int = 4_000_000) -> np.ndarray:
    """Return per row i: sum_k sum_j |(A^k B)_ij| (the l1 norm of x_i's impulse response from each input).

    Chunks of 512 samples; after the sum stops growing, the tail is bounded by the last chunk
    times the geometric factor of the spectral radius. Infinite when it does not converge.
    """
    m = A.shape[0]
    if m == 0:
        return np.zeros(0)
    L = 512
    P = [np.eye(m)]
    for _ in range(L - 1):
        P.append(A @ P[-1])
    P = np.array(P)
    AL = A @ P[-1]
    rho = float(np.max(np.abs(np.linalg.eigvals(A))))
    if rho >= 1.0 - 1e-13:
        return np.full(m, np.inf)
    total = np.zeros(m)
    Bk = B.copy()
    for k in range(0, kmax, L):
        chunk = np.abs(P @ Bk).sum(axis=(0, 2))
        total += chunk
        Bk = AL @ Bk
        if np.all(chunk <= tol * np.maximum(total, 1e-300)):
            g = rho ** L
            return total + chunk * g / (1.0 - g)
    return np.full(m, np.inf)


def _depends(Ad: np.ndarray, rows: range) -> dict:
    """Return {i: sorted states that x_i depends on} within a block (transitive closure of Ad's pattern)."""
    dep = {}
    for i in rows:
        seen, todo = {i}, [i]
        while todo:
            r = todo.pop()
            for k in rows:
                if k not in seen and Ad[r, k] != 0.0:
                    seen.add(k)
                    todo.append(k)
        dep[i] = sorted(seen)
    return dep


def _state_ranges(real, e_max_v: float, out_range_v: float) -> tuple:
    """Return (bound per state [state units], integrator flags): l1 norm x 65535 codes, or the integrator span.

    Raises DesignError for a state with no finite l1 norm outside the anti-windup set
    (an unstable or marginal mode: no scaling can hold it).
    """
    n = real.n
    fs_hz = np.zeros(n)
    integ = [False] * n
    for b in real.blocks:
        rows = range(b.start, b.start + b.size)
        dep = _depends(real.Ad, rows)
        for i in rows:
            sub = dep[i]
            A = np.eye(len(sub)) + real.Ad[np.ix_(sub, sub)]
            l1 = _l1_rows(A, real.B[sub])[sub.index(i)]
            if math.isfinite(l1):
                fs_hz[i] = l1 * e_max_v
                continue
            if i not in b.integrator_states:
                rho = max(abs(z) for z in b.poles)
                raise DesignError(f"controller cannot be scaled: state x{i} ({b.describe(real.fs_hz)}) has no finite "
                                  f"l1 norm (pole |z| = {rho:.9g}) and is not in the anti-windup set")
            c = float(np.max(np.abs(real.C[:, i])))
            fs_hz[i] = INTEGRATOR_SPAN * out_range_v / c if c > 0 else float(np.max(np.abs(real.B[i]))) * e_max_v * 1e3
            integ[i] = True
    return fs_hz, tuple(integ)


def _row_shift(coefs: list, opnd_max: list, arith: Arith, what: str) -> tuple:
    """Return (integer coefficients, shift f): the largest f with every |coef 2^f| <= coef_max and
    sum |coef_int| |operand|max <= 2^62. Raises DesignError when even f = 0 cannot hold the row."""
    cmax = max((abs(c) for c in coefs), default=0.0)
    if cmax == 0.0:
        return [0] * len(coefs), 0
    f = min(62, int(math.floor(math.log2(arith.coef_max / cmax))))
    while f >= 0:
        ints = [int(round(c * 2.0 ** f)) for c in coefs]
        if max(abs(v) for v in ints) <= arith.coef_max and \
                sum(abs(v) * m for v, m in zip(ints, opnd_max)) <= ACC_LIMIT:
            return ints, f
        f -= 1
    raise DesignError(f"controller cannot be scaled at {arith.name}: {what} needs a coefficient of {cmax:.3g} LSB per "
                      f"LSB, beyond the {arith.coef_bits}-bit word or the int64 accumulator")


def _terms(ints: list, ops: list) -> tuple:
    return tuple((int(c), op) for c, op in zip(ints, ops) if c != 0)


def _state_rows(real, p: list, lsb_in: float, xb: list, e_max: int, arith: Arith) -> list:
    """Return per state i: (terms of its own part, terms of its input part, shift)."""
    rows = []
    for b in real.blocks:
        for i in range(b.start, b.start + b.size):
            ks = [k for k in range(b.start, b.start + b.size) if real.Ad[i, k] != 0.0]
            js = [j for j in range(2) if abs(real.B[i, j]) > 1e-13 * max(np.max(np.abs(real.B[i])), 1e-300)]
            a = [real.Ad[i, k] * 2.0 ** (p[k] - p[i]) for k in ks]
            bb = [real.B[i, j] * lsb_in * 2.0 ** (-p[i]) for j in js]
            ints, f = _row_shift(a + bb, [xb[k] for k in ks] + [e_max] * len(js), arith, f"state x{i}'s row")
            rows.append((_terms(ints[:len(ks)], [("x", k) for k in ks]),
                         _terms(ints[len(ks):], [("e", j) for j in js]), f))
    return rows


def _output_rows(real, p: list, lsb_in: float, lsb_out: float, xb: list, e_max: int, arith: Arith) -> list:
    """Return per output j: (terms, shift) of Y_j in DAC codes."""
    out = []
    for j in range(2):
        top = max(float(np.max(np.abs(real.C[j]), initial=0.0)), 1e-300)
        ks = [i for i in range(real.n) if abs(real.C[j, i]) > 1e-13 * top]
        js = [k for k in range(2) if real.D[j, k] != 0.0]
        c = [real.C[j, i] * 2.0 ** p[i] / lsb_out for i in ks] + [real.D[j, k] * lsb_in / lsb_out for k in js]
        ints, f = _row_shift(c, [xb[i] for i in ks] + [e_max] * len(js), arith, f"output u{'xy'[j]}'s row")
        out.append((_terms(ints, [("x", i) for i in ks] + [("e", k) for k in js]), f))
    return out


def _scaled_system(n: int, rows: list) -> tuple:
    """Return (A_s, B_s, rounding per row) of the quantized state update in LSB units."""
    A = np.eye(n)
    B = np.zeros((n, 2))
    for i, (own, inp, f) in enumerate(rows):
        for c, (_, k) in own:
            A[i, k] += c / 2.0 ** f
        for c, (_, j) in inp:
            B[i, j] += c / 2.0 ** f
    return A, B


def _lsb_bounds(real, rows: list, integ: tuple, e_max: int, arith: Arith) -> list:
    """Return the proven |X_i| bound [LSB] of the quantized update (integrators: the clamp XM)."""
    A, B = _scaled_system(real.n, rows)
    aw = {i for b in real.blocks for i in b.integrator_states}
    bound = [0] * real.n
    for b in real.blocks:
        brows = range(b.start, b.start + b.size)
        dep = _depends(A - np.eye(real.n), brows)
        for i in brows:
            if integ[i]:
                bound[i] = arith.state_max
                continue
            sub = dep[i]
            As = A[np.ix_(sub, sub)]
            rho_in = np.diag([1.0 if k in aw else 0.5 for k in sub])
            k = sub.index(i)
            b_e = _l1_rows(As, B[sub])[k] * e_max
            b_r = _l1_rows(As, rho_in)[k]
            bound[i] = int(math.ceil(b_e + b_r)) + 1 if math.isfinite(b_e + b_r) else arith.state_max + 1
    return bound


def _needs(real, fs_phys: np.ndarray, lsb_out: float) -> list:
    """Return the bits each state needs: sign + log2(range / resolution).

    The resolution: one LSB of x_i may move the output it drives most by at most 2^-GUARD_BITS
    DAC codes (its rounding stays 1/16 below what the DAC resolves). A state no output reads
    directly needs what the states that read it need.
    """
    n = real.n
    need = [0] * n
    for i in range(n):
        ratio = float(np.max(np.abs(real.C[:, i]), initial=0.0)) * fs_phys[i] / lsb_out
        if ratio > 0:
            need[i] = 1 + max(1, int(math.ceil(math.log2(max(ratio, 1.0) * 2.0 ** GUARD_BITS))))
    for _ in range(n):
        for i in range(n):
            if need[i] == 0:
                need[i] = max((need[k] for k in range(n) if k != i and real.Ad[k, i] != 0.0), default=0)
    return [max(v, 2) for v in need]


def _limits_codes(u_min, u_max, lsb: float, bits: int) -> tuple:
    lo_c, hi_c = -(2 ** (bits - 1)), 2 ** (bits - 1) - 1
    lo = tuple(max(lo_c, int(math.ceil(v / lsb - 1e-9))) for v in u_min)
    hi = tuple(min(hi_c, int(math.floor(v / lsb + 1e-9))) for v in u_max)
    return lo, hi


def _scale(real, fs_phys, integ, lsb_in, lsb_out, e_max, arith) -> tuple:
    """Return (exponents p, state rows, output rows, bounds): the smallest LSBs whose proven bound fits."""
    xm = arith.state_max
    p = [int(math.ceil(math.log2(max(v, 1e-300) / xm))) for v in fs_phys]
    xb = [xm] * real.n
    for _ in range(8):
        rows = _state_rows(real, p, lsb_in, xb, e_max, arith)
        bound = _lsb_bounds(real, rows, integ, e_max, arith)
        over = [i for i in range(real.n) if bound[i] > xm]
        if not over:
            return p, rows, _output_rows(real, p, lsb_in, lsb_out, xb, e_max, arith), bound
        for i in over:
            p[i] += max(1, int(math.ceil(math.log2(bound[i] / xm))))
    raise DesignError(f"controller cannot be scaled at {arith.name}: state x{over[0]}'s bound {bound[over[0]]} LSB "
                      f"stays above the {arith.state_bits}-bit word")


def _node_bound(terms, shift, opnd_bound) -> int:
    s = sum(abs(c) * opnd_bound(op) for c, op in terms)
    return (s >> shift) + 1 if shift else s


def _nodes(real, rows, outs, bound, e_max, arith) -> tuple:
    """Return (nodes, aw_blocks): the phase-A rows (outputs, increments, split rows), then the du rows."""
    def ob(op):
        return e_max if op[0] == "e" else bound[op[1]] if op[0] == "x" else in_bound[op[1]]
    in_bound = {}
    nodes = [Node(f"y{j}", "y", j, t, f, _node_bound(t, f, ob)) for j, (t, f) in enumerate(outs)]
    aw_blocks = []
    for bi, b in enumerate(real.blocks):
        for i in range(b.start, b.start + b.size):
            own, inp, f = rows[i]
            if i in b.integrator_states:
                in_bound[i] = _node_bound(inp, f, ob)
                if in_bound[i] > arith.state_max:
                    raise DesignError(f"controller cannot be scaled at {arith.name}: state x{i}'s input increment "
                                      f"reaches {in_bound[i]} LSB, beyond the {arith.state_bits}-bit word")
                nodes += [Node(f"own{i}", "own", i, own, f, _node_bound(own, f, ob), bi),
                          Node(f"in{i}", "in", i, inp, f, in_bound[i], bi)]
            else:
                nodes.append(Node(f"dx{i}", "dx", i, own + inp, f, _node_bound(own + inp, f, ob), bi))
    for bi, b in enumerate(real.blocks):
        if not b.integrator_states:
            continue
        dus = []
        for j in range(2):
            cj = dict((op[1], c) for c, op in outs[j][0] if op[0] == "x")
            t = tuple((cj[i], ("in", i)) for i in b.integrator_states if i in cj)
            nd = Node(f"du{bi}_{j}", "du", j, t, 0, _node_bound(t, 0, ob), bi)
            if nd.bound > ACC_LIMIT:
                raise DesignError(f"controller cannot be scaled at {arith.name}: the anti-windup test of block {bi} "
                                  "overflows the int64 accumulator")
            nodes.append(nd)
            dus.append(nd.name)
        aw_blocks.append((tuple(b.integrator_states), tuple(dus)))
    return tuple(nodes), tuple(aw_blocks)


def check_arith(arith) -> Arith:
    """Return the ``Arith`` named ``arith`` ("q31" or "q15"); raise ValueError otherwise."""
    if isinstance(arith, Arith):
        return arith
    if arith not in ARITHS:
        raise ArgumentError(f"arith must be one of {', '.join(ARITHS)}; got {arith!r}")
    return ARITHS[arith]


def fixed_realization(ctrl, stage=None, *, arith="q31", antiwindup_hz: float = 10.0, strict: bool = True,
                      real=None) -> FixedRealization:
    """Return the ``FixedRealization`` of ``ctrl`` for ``stage``'s converters at word lengths ``arith``.

    Parameters
    ----------
    ctrl : nanoscan.formats.Controller
        Discrete controller, input e [V] (sensor volts), output u [V].
    stage : nanoscan.stage.Stage, optional
        Its converters (bits, range) and output limits; default preset ``yong2009``.
    arith : {"q31", "q15"} or Arith
        Word lengths: q31 = 32-bit coefficients and states, q15 = 16-bit; int64 accumulators.
    antiwindup_hz : float
        As ``realize`` [Hz].
    strict : bool
        True: refuse a state whose range over resolution needs more bits than the word
        (``needs``); False: build anyway and list them in ``shortfall`` (for studies of the cost).
    real : Realization, optional
        The float realization to quantize (default ``realize(ctrl, antiwindup_hz=...)``).

    Returns
    -------
    FixedRealization

    Raises
    ------
    ValueError
        A bad ``arith``; a word too short for a state's dynamic range (names the state and the bits it needs).
    DesignError
        The controller cannot be scaled without overflow at this width (names the node).
    """
    a = check_arith(arith)
    stage = load_stage("yong2009") if stage is None else stage
    conv = stage.converters
    lsb = float(conv.lsb_v)
    e_max = 2 ** conv.bits - 1
    u_min, u_max = output_limits(stage)
    real = realize(ctrl, antiwindup_hz=antiwindup_hz) if real is None else real
    fs_phys, integ = _state_ranges(real, e_max * lsb, max(max(map(abs, u_min)), max(map(abs, u_max))))
    needs = _needs(real, fs_phys, lsb)      # converters: the same LSB in and out
    short = tuple((f"x{i}", nb) for i, nb in enumerate(needs) if nb > a.state_bits)
    if short and strict:
        i = int(short[0][0][1:])
        blk = next(b for b in real.blocks if b.start <= i < b.start + b.size)
        raise ArgumentError(f"word length too short: state x{i} ({blk.describe(real.fs_hz).split(':')[0]}) needs "
                         f"{short[0][1]} bits for its dynamic range; --arith {a.name} has {a.state_bits}")
    p, rows, outs, bound = _scale(real, fs_phys, integ, lsb, lsb, e_max, a)
    nodes, aw_blocks = _nodes(real, rows, outs, bound, e_max, a)
    lo, hi = _limits_codes(u_min, u_max, lsb, conv.bits)
    return FixedRealization(arith=a, fs_hz=real.fs_hz, n=real.n, nodes=nodes, state_lsb=tuple(2.0 ** v for v in p),
                            state_bound=tuple(bound), integrator=integ, aw_blocks=aw_blocks, u_min_code=lo,
                            u_max_code=hi, lsb_in_v=lsb, lsb_out_v=lsb, e_max=e_max, real=real,
                            needs=tuple((f"x{i}", nb) for i, nb in enumerate(needs)), shortfall=short,
                            meta=dict(real.meta))


class FixedStep:
    """The integer step of a ``FixedRealization``, sample by sample (exact: int64 arithmetic within proven bounds).

    ``step(r, v)`` takes the reference and ADC codes of both axes and returns (u codes, mask);
    the mask has bit j set where output j saturated, as the generated C's return value.
    """

    def __init__(self, fx: FixedRealization):
        self.fx = fx
        n = fx.n
        ops = {("e", 0): 0, ("e", 1): 1, **{("x", i): 2 + i for i in range(n)}}
        ph_a = [nd for nd in fx.nodes if nd.kind != "du"]
        ph_b = [nd for nd in fx.nodes if nd.kind == "du"]
        self._ma = np.zeros((len(ph_a), 2 + n), dtype=np.int64)
        for r, nd in enumerate(ph_a):
            for c, op in nd.terms:
                self._ma[r, ops[op]] += c
        self._sh = np.array([nd.shift for nd in ph_a], dtype=np.int64)
        self._half = np.array([(1 << (nd.shift - 1)) if nd.shift else 0 for nd in ph_a], dtype=np.int64)
        self._iy = [next(r for r, nd in enumerate(ph_a) if nd.kind == "y" and nd.index == j) for j in range(2)]
        self._dx = np.zeros(n, dtype=np.int64)
        self._rdx = [(nd.index, r) for r, nd in enumerate(ph_a) if nd.kind == "dx"]
        self._own = {nd.index: r for r, nd in enumerate(ph_a) if nd.kind == "own"}
        self._in = {nd.index: r for r, nd in enumerate(ph_a) if nd.kind == "in"}
        self._du = {nd.name: nd for nd in ph_b}
        self._lo = np.array(fx.u_min_code, dtype=np.int64)
        self._hi = np.array(fx.u_max_code, dtype=np.int64)
        self._xm = fx.arith.state_max
        self._aw = np.array([i for states, _ in fx.aw_blocks for i in states], dtype=np.int64)
        self.opv = np.zeros(2 + n, dtype=np.int64)
        self.reset()

    def reset(self) -> None:
        """Clear the state."""
        self.opv[2:] = 0

    @property
    def x(self) -> np.ndarray:
        """The state X [LSB] (a copy)."""
        return self.opv[2:].copy()

    def step(self, r, v, ff_codes=None) -> tuple:
        """Return (U, mask): the DAC codes (2,) and the saturation mask after one sample of codes r, v.

        ``ff_codes`` (optional, 2 floats): a feedforward [DAC codes] added to the output rows'
        accumulators at their own resolution (``rint(ff 2^g_j)``), before their rounding and the
        saturation: a target that adds its feedforward inside the step (not in the generated C).
        """
        opv = self.opv
        opv[0] = int(r[0]) - int(v[0])
        opv[1] = int(r[1]) - int(v[1])
        acc = self._ma @ opv
        if ff_codes is not None:
            for j in range(2):
                acc[self._iy[j]] += int(np.rint(ff_codes[j] * 2.0 ** int(self._sh[self._iy[j]])))
        val = (acc + self._half) >> self._sh
        y = val[self._iy]
        u = np.minimum(np.maximum(y, self._lo), self._hi)
        direction = np.where(y > self._hi, 1, np.where(y < self._lo, -1, 0))
        dx = self._dx
        for i, r_ in self._rdx:
            dx[i] = val[r_]
        for states, dus in self.fx.aw_blocks:
            held = False
            if direction.any():
                for j, name in enumerate(dus):
                    nd = self._du[name]
                    du = sum(c * int(val[self._in[op[1]]]) for c, op in nd.terms)
                    held = held or (direction[nd.index] > 0 and du > 0) or (direction[nd.index] < 0 and du < 0)
            for i in states:
                dx[i] = val[self._own[i]] + (0 if held else val[self._in[i]])
        opv[2:] += dx
        if self._aw.size:
            opv[2 + self._aw] = np.clip(opv[2 + self._aw], -self._xm, self._xm)
        return u, int(direction[0] != 0) | (int(direction[1] != 0) << 1)

    def run(self, r, v) -> tuple:
        """Return (U (N, 2), mask (N,)) over code arrays r, v of shape (N, 2), from the current state."""
        r = np.asarray(r, dtype=np.int64)
        v = np.asarray(v, dtype=np.int64)
        U = np.empty((r.shape[0], 2), dtype=np.int64)
        S = np.empty(r.shape[0], dtype=np.int64)
        for k in range(r.shape[0]):
            U[k], S[k] = self.step(r[k], v[k])
        return U, S


def run_fixed(fx: FixedRealization, r, v) -> tuple:
    """Return (U (N, 2), mask (N,)): the integer step from reset over codes r, v (the exported vectors' oracle)."""
    return FixedStep(fx).run(r, v)


def rnd_int(a: int, f: int) -> int:
    """Alias of ``rnd`` on Python integers (unbounded): the scalar definition the vectorized step follows."""
    return rnd(a, f)


@dataclass(frozen=True)
class FixedReport:
    """Figures of a fixed-point realization against its float controller.

    ``sqnr_db`` per output: measured over ``n_samples`` of white input codes in the linear
    range (the float controller, unrounded, fed the same codes, is the signal; the difference
    is the noise, the DAC code rounding included). ``fr_error``: max over 1 Hz .. 0.45 fs of
    ||K_q - K|| / ||K|| (2-norms of the 2x2 responses), K_q from the quantized coefficients.
    ``headroom_bits`` per state.
    """

    arith: str
    sqnr_db: tuple
    fr_error: float
    fr_error_hz: float
    headroom_bits: tuple
    n_samples: int
    seed: int


def quantized_ss(fx: FixedRealization) -> tuple:
    """Return (A, B, C, D) of the quantized linear controller, inputs and outputs in codes, states in LSB."""
    n = fx.n
    A, B = np.eye(n), np.zeros((n, 2))
    C, D = np.zeros((2, n)), np.zeros((2, 2))
    for nd in fx.nodes:
        if nd.kind == "du":
            continue
        s = 2.0 ** -nd.shift
        for c, (kind, k) in nd.terms:
            if nd.kind == "y":
                (C if kind == "x" else D)[nd.index, k] += c * s
            else:
                (A if kind == "x" else B)[nd.index, k] += c * s
    return A, B, C, D


def _frf(A, B, C, D, z) -> np.ndarray:
    n = A.shape[0]
    return np.array([C @ np.linalg.solve(zi * np.eye(n) - A, B) + D for zi in z])


def fixed_report(fx: FixedRealization, *, n_samples: int = 20000, seed: int = 1) -> FixedReport:
    """Return the ``FixedReport`` of ``fx``: SQNR, frequency-response error, headroom.

    Parameters
    ----------
    fx : FixedRealization
        The integer controller (its ``real`` is the float reference).
    n_samples : int
        Samples of the SQNR measurement (white codes scaled to keep the outputs linear).
    seed : int
        Seed of those inputs.

    Returns
    -------
    FixedReport
    """
    from nanoscan.export.reference import run_reference   # noqa: PLC0415  (imported lazily: only for the report)
    real, lsb = fx.real, fx.lsb_in_v
    f = np.geomspace(1.0, 0.45 * fx.fs_hz, 300)
    z = np.exp(2j * np.pi * f / fx.fs_hz)
    K = _frf(real.A, real.B, real.C, real.D, z)
    Kq = _frf(*quantized_ss(fx), z)
    rel = np.array([np.linalg.norm(a - b, 2) / max(np.linalg.norm(b, 2), 1e-300) for a, b in zip(Kq, K)])
    rng = np.random.default_rng(seed)
    v = rng.standard_normal((n_samples, 2))
    lin = run_reference(real, np.zeros_like(v), v, [-np.inf] * 2, [np.inf] * 2).u
    room = 0.5 * min(min(map(abs, fx.u_min_code)), min(map(abs, fx.u_max_code)))
    v = np.rint(v * room / max(float(np.max(np.abs(lin))), 1e-300)).astype(np.int64)   # peak output: room codes
    U, _ = run_fixed(fx, np.zeros_like(v), v)
    ref = run_reference(real, np.zeros((n_samples, 2)), v * lsb, [-np.inf] * 2, [np.inf] * 2).u / lsb
    err = U - ref
    sq = tuple(float(10 * np.log10(np.sum(ref[:, j] ** 2) / max(np.sum(err[:, j] ** 2), 1e-300))) for j in range(2))
    k = int(np.argmax(rel))
    return FixedReport(arith=fx.arith.name, sqnr_db=sq, fr_error=float(rel[k]), fr_error_hz=float(f[k]),
                       headroom_bits=fx.headroom_bits, n_samples=n_samples, seed=seed)
