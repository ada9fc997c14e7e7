"""Synthesizable Verilog-2005 of a q31 ``FixedRealization`` (``nanoscan export-hdl``), bit-identical to the C.

Architecture: ``lanes`` multiply-accumulate lanes run the rows of ``nanoscan.export.fixed``
from a constant schedule (one term per lane per clock: a registered ``coef x operand``
product, then the int64 accumulation that starts from the rounding half, then the
arithmetic shift ``>>>`` by the row's shift = ``rnd``: nearest, ties toward +infinity).
Phase A computes the outputs and the state rows from the sampled errors and the states;
phase B the anti-windup tests (``du``) from the input halves of the anti-windup rows; a
last clock saturates the outputs, decides the holds, clamps and writes the states and
raises ``out_valid``. No vendor IP: plain ``*``, ``+``, ``>>>`` and ``case`` ROMs.

Timing: the edge that samples ``sample_valid`` high latches ``e = r - v`` (edge 0); term t of
a lane is multiplied at edge t + 1 and accumulated at t + 2, a row's value is stored at the
edge after its last term; ``out_valid`` is high for the one cycle that starts at edge
``latency_cycles``; ``sample_valid`` is ignored until then, and a new sample may come on any
cycle after ``out_valid``.
"""
from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nanoscan.errors import ArgumentError, DesignError
from nanoscan.export.exporter import check_sample_rate, write_file_set
from nanoscan.export.fixed import FixedRealization, fixed_realization, fixed_report, run_fixed
from nanoscan.export.qformat import vector_codes
from nanoscan.stage import load as load_stage

#: Verilog-2005 keywords a prefix must not be (``P_controller`` is always a new identifier, but
#: the prefix also names the files and the testbench's module).
_VERILOG_KEYWORDS = {
    "always", "and", "assign", "automatic", "begin", "buf", "case", "casex", "casez", "cell", "cmos", "config",
    "deassign", "default", "defparam", "design", "disable", "edge", "else", "end", "endcase", "endconfig",
    "endfunction", "endgenerate", "endmodule", "endprimitive", "endspecify", "endtable", "endtask", "event", "for",
    "force", "forever", "fork", "function", "generate", "genvar", "highz0", "highz1", "if", "ifnone", "incdir",
    "include", "initial", "inout", "input", "instance", "integer", "join", "large", "liblist", "library",
    "localparam", "macromodule", "medium", "module", "nand", "negedge", "nmos", "nor", "noshowcancelled", "not",
    "notif0", "notif1", "or", "output", "parameter", "pmos", "posedge", "primitive", "pull0", "pull1", "pulldown",
    "pullup", "pulsestyle_onevent", "pulsestyle_ondetect", "rcmos", "real", "realtime", "reg", "release", "repeat",
    "rnmos", "rpmos", "rtran", "rtranif0", "rtranif1", "scalared", "showcancelled", "signed", "small", "specify",
    "specparam", "strong0", "strong1", "supply0", "supply1", "table", "task", "time", "tran", "tranif0", "tranif1",
    "tri", "tri0", "tri1", "triand", "trior", "trireg", "unsigned", "use", "uwire", "vectored", "wait", "wand",
    "weak0", "weak1", "while", "wire", "wor", "xnor", "xor",
}
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
#: Zynq-7010 (xc7z010): DSP48E1 slices and LUTs, and the issue's budget for both axes.
ZYNQ7010 = {"DSP48E1": 80, "LUT": 17600, "FF": 35200}
BUDGET = {"DSP48E1": 40, "LUT": 0.15 * 17600}
TARGET_FRACTION = 0.01   # a sample must finish within 1 % of its period
MAX_LANES = 10           # 4 DSP48E1 per 32 x 32 multiplier: 40 at most


def check_hdl_prefix(prefix: str) -> str:
    """Return ``prefix`` if ``prefix_controller`` is a Verilog identifier; raise ValueError otherwise."""
    if not isinstance(prefix, str) or not _IDENT.match(prefix) or len(prefix) > 40:
        raise ArgumentError(f"prefix must be a Verilog identifier ([A-Za-z_][A-Za-z0-9_]*, at most 40 characters); "
                         f"got {prefix!r}")
    if prefix in _VERILOG_KEYWORDS:
        raise ArgumentError(f"prefix must not be a Verilog keyword; got {prefix!r}")
    return prefix


@dataclass(frozen=True)
class Schedule:
    """The constant program of the lanes: per lane, per cycle, a term (coef, operand, node) or None."""

    lanes: int
    slots: tuple             # slots[lane][cyc] = (coef, operand index, node name, first, last) or None
    phase_b_start: int
    n_cycles: int
    latency_cycles: int


def _operands(fx) -> dict:
    """Return {operand: index}: e0, e1, the states, the anti-windup input halves."""
    ops = {("e", 0): 0, ("e", 1): 1}
    ops.update({("x", i): 2 + i for i in range(fx.n)})
    k = 2 + fx.n
    for nd in fx.nodes:
        if nd.kind == "in":
            ops[("in", nd.index)] = k
            k += 1
    return ops


def _assign(nodes, lanes: int) -> list:
    """Return per lane the list of nodes: units (an output row, or the rows of one block) largest
    first, each onto the lane with room that already reads most of its operands (the operand
    multiplexers are the largest part of the fabric), else onto the least-loaded lane."""
    units = {}
    for nd in nodes:
        units.setdefault(nd.name if nd.kind in ("y", "du") else f"b{nd.block}", []).append(nd)
    total = sum(len(d.terms) for d in nodes)
    target = -(-total // max(lanes, 1))
    split = []
    for u in units.values():        # a block larger than a lane's share goes row by row
        split += [u] if sum(len(d.terms) for d in u) <= target else [[d] for d in u]
    units = sorted(split, key=lambda u: -sum(len(d.terms) for d in u))
    load, seen = [0] * lanes, [set() for _ in range(lanes)]
    out = [[] for _ in range(lanes)]
    for u in units:
        size = sum(len(d.terms) for d in u)
        ops = {op for d in u for _, op in d.terms}
        fits = [i for i in range(lanes) if load[i] + size <= target]
        i = max(fits, key=lambda k: (len(ops & seen[k]), -load[k])) if fits else int(np.argmin(load))
        out[i] += u
        load[i] += size
        seen[i] |= ops
    return out


def _direct(nd, fx) -> bool:
    """True when the plain state row ``nd`` can accumulate x_i itself: x_i + rnd(a, f) = rnd(2^f x_i + a, f)."""
    a = fx.arith
    return nd.kind == "dx" and 2 ** nd.shift <= a.coef_max and \
        2 ** nd.shift * a.state_max + sum(abs(c) * a.state_max for c, _ in nd.terms) + \
        fx.e_max * sum(abs(c) for c, op in nd.terms if op[0] == "e") < 2 ** 62


def _with_state(nd, fx):
    """Return ``nd`` with the exact term 2^f x_i first when ``_direct``: the lane then yields the new state."""
    if not _direct(nd, fx):
        return nd
    return type(nd)(name=nd.name, kind=nd.kind, index=nd.index, terms=((2 ** nd.shift, ("x", nd.index)),) + nd.terms,
                    shift=nd.shift, bound=fx.arith.state_max, block=nd.block)


def schedule(fx, lanes: int) -> Schedule:
    """Return the ``Schedule`` of ``fx`` on ``lanes`` lanes (phase A, two drain cycles, phase B)."""
    ops = _operands(fx)
    a = [_with_state(nd, fx) for nd in fx.nodes if nd.kind != "du" and nd.terms]
    b = [nd for nd in fx.nodes if nd.kind == "du" and nd.terms]

    def flat(nodes):
        seq = []
        for nd in nodes:
            for t, (c, op) in enumerate(nd.terms):
                seq.append((c, ops[op], nd.name, t == 0, t == len(nd.terms) - 1))
        return seq
    la = [flat(x) for x in _assign(a, lanes)]
    ta = max((len(s) for s in la), default=0)
    lb = [flat(x) for x in _assign(b, lanes)]
    tb = max((len(s) for s in lb), default=0)
    start_b = ta + 2 if tb else ta
    n = start_b + tb
    slots = []
    for sa, sb in zip(la, lb):
        row = sa + [None] * (start_b - len(sa)) + sb
        slots.append(tuple(row + [None] * (n - len(row))))
    # the last term is multiplied at edge n, accumulated at n + 1, stored at n + 2; the final
    # clock (saturation, holds, states, out_valid) is edge n + 3 (edge 1 when there are no terms)
    return Schedule(lanes=lanes, slots=tuple(slots), phase_b_start=start_b, n_cycles=n,
                    latency_cycles=n + 3 if n else 1)


def _w(bound: int) -> int:
    """Signed width holding |value| <= bound."""
    return max(2, int(bound).bit_length() + 1)


def _sig(v: int, w: int) -> str:
    return f"-{w}'sd{-v}" if v < 0 else f"{w}'sd{v}"


def _lane_rom(fx, sch: Schedule, lane: int, names: dict, opname: dict) -> list:
    """Return the combinational ROM of one lane: coefficient, operand, first/last, half, node id per cycle."""
    cw, ow = fx.arith.coef_bits, fx.arith.state_bits
    by = {nd.name: nd for nd in fx.nodes}
    L = lane
    v = [f"    // lane {L}: one term per cycle",
         f"    reg signed [{cw - 1}:0] ca{L};", f"    reg signed [{ow - 1}:0] oa{L};",
         f"    reg va{L}, fa{L}, la{L};", f"    reg signed [63:0] ha{L};", f"    reg [7:0] da{L};",
         "    always @* begin",
         f"        ca{L} = {cw}'sd0; oa{L} = {ow}'sd0; va{L} = 1'b0; fa{L} = 1'b0; la{L} = 1'b0; "
         f"ha{L} = 64'sd0; da{L} = 8'd0;", "        case (cyc)"]
    for t, s in enumerate(sch.slots[lane]):
        if s is None:
            continue
        c, op, node, first, last = s
        sh = by[node].shift
        half = (1 << (sh - 1)) if sh else 0
        v.append(f"        {t}: begin ca{L} = {_sig(c, cw)}; oa{L} = {opname[op]}; va{L} = 1'b1; fa{L} = 1'b{int(first)}; "
                 f"la{L} = 1'b{int(last)}; ha{L} = 64'sd{half}; da{L} = 8'd{names[node]}; end")
    v += ["        default: ;", "        endcase", "    end"]
    return v


def _lane_widths(fx, slots) -> tuple:
    """Return (product, accumulator) widths of a lane: the largest |coef| x operand bound, and the
    largest rounding half + sum of them over one row, as signed widths."""
    ob = {("e", 0): fx.e_max, ("e", 1): fx.e_max}
    ob.update({("x", i): fx.state_bound[i] for i in range(fx.n)})
    ob.update({("in", nd.index): nd.bound for nd in fx.nodes if nd.kind == "in"})
    idx = {k: op for op, k in _operands(fx).items()}
    by = {nd.name: nd for nd in fx.nodes}
    pmax, sums = 1, {}
    for s in slots:
        if s is None:
            continue
        c, op, node, _, _ = s
        pr = abs(c) * ob[idx[op]]
        pmax = max(pmax, pr)
        sh = by[node].shift
        sums[node] = sums.get(node, (1 << (sh - 1)) if sh else 0) + pr
    return min(_w(pmax), 64), min(_w(max(sums.values(), default=1)), 64)


def _lane_pipe(fx, sch: Schedule, lane: int, names: dict) -> list:
    """Return the lane's product, accumulator and store registers."""
    cw, ow = fx.arith.coef_bits, fx.arith.state_bits
    by = {nd.name: nd for nd in fx.nodes}
    L = lane
    pw, aw = _lane_widths(fx, sch.slots[lane])
    v = [f"    // lane {L}: products within {pw} bits, sums within {aw} bits (proven from the operands' bounds)",
         f"    reg signed [{pw - 1}:0] p{L};", f"    reg signed [{aw - 1}:0] acc{L};", f"    reg signed [63:0] h{L};",
         f"    reg v{L}, f{L}, l{L}, fin{L};", f"    reg [7:0] d{L}, dd{L};",
         "    always @(posedge clk) begin",
         f"        if (rst) begin v{L} <= 1'b0; fin{L} <= 1'b0; end else begin",
         f"            v{L} <= busy && va{L}; fin{L} <= v{L} && l{L};", "        end",
         f"        p{L} <= ca{L} * oa{L};", f"        f{L} <= fa{L}; l{L} <= la{L}; h{L} <= ha{L}; d{L} <= da{L};",
         f"        if (v{L}) acc{L} <= (f{L} ? h{L} : acc{L}) + p{L};", f"        dd{L} <= d{L};",
         f"        if (fin{L}) begin", f"            case (dd{L})"]
    for name, k in names.items():
        v.append(f"            8'd{k}: n_{name} <= acc{L} >>> {by[name].shift};")
    v += ["            default: ;", "            endcase", "        end", "    end"]
    return v


def _final(fx, aw_held: list) -> list:
    """Return the last clock: output saturation, anti-windup holds, clamped state writes, out_valid."""
    xm, ow = fx.arith.state_max, fx.arith.state_bits
    by = {nd.name: nd for nd in fx.nodes}
    v = ["    // the last clock: saturate, decide the holds, write the states"]
    for j in range(2):
        v += [f"    wire hi{j} = n_y{j} > {_sig(fx.u_max_code[j], 64)};", f"    wire lo{j} = n_y{j} < {_sig(fx.u_min_code[j], 64)};",
              f"    wire signed [15:0] uc{j} = hi{j} ? {_sig(fx.u_max_code[j], 16)} : (lo{j} ? {_sig(fx.u_min_code[j], 16)} "
              f": n_y{j}[15:0]);"]
    for b, (states, dus) in enumerate(fx.aw_blocks):
        conds = [f"(hi{by[d].index} && n_{d} > 0) || (lo{by[d].index} && n_{d} < 0)" for d in dus if by[d].terms]
        expr = " || ".join(conds) if conds else "1'b0"
        v.append(f"    wire held{b} = {expr};")
        aw_held += [(i, b) for i in states]
    held = dict(aw_held)
    for i in range(fx.n):
        if i in held:
            inc = f"n_own{i} + (held{held[i]} ? 0 : n_in{i})"
            w = max(by[f"own{i}"].bound + by[f"in{i}"].bound, 1)
        elif _direct(by[f"dx{i}"], fx):    # the lane accumulated the new state (proven within the word)
            v.append(f"    wire signed [{ow - 1}:0] xn{i} = n_dx{i}[{ow - 1}:0];")
            continue
        else:                               # proven within the word: no clamp
            v.append(f"    wire signed [{ow - 1}:0] xn{i} = x{i} + n_dx{i};")
            continue
        tw = max(_w(w), ow) + 2
        v += [f"    wire signed [{tw - 1}:0] t{i} = x{i} + {inc};",
              f"    wire signed [{ow - 1}:0] xn{i} = t{i} > {_sig(xm, tw)} ? {_sig(xm, ow)} : "
              f"(t{i} < {_sig(-xm, tw)} ? {_sig(-xm, ow)} : t{i}[{ow - 1}:0]);"]
    v += ["    always @(posedge clk) begin", "        if (rst) begin",
          "            out_valid <= 1'b0; ux_r <= 16'sd0; uy_r <= 16'sd0;"]
    v += [f"            x{i} <= {ow}'sd0;" for i in range(fx.n)]
    v += ["        end else if (busy && cyc == LAST) begin",
          "            out_valid <= 1'b1; ux_r <= uc0; uy_r <= uc1;"]
    v += [f"            x{i} <= xn{i};" for i in range(fx.n)]
    v += ["        end else begin", "            out_valid <= 1'b0;", "        end", "    end"]
    return v


def generate_verilog(fx: FixedRealization, prefix: str, sch: Schedule, *, clock_hz: float,
                     source_name: str = "controller.json") -> str:
    """Return the text of ``prefix_controller.v``: the top module ``prefix_controller``."""
    P = check_hdl_prefix(prefix)
    ow = fx.arith.state_bits
    ops = _operands(fx)
    opname = {k: ("e0" if op == ("e", 0) else "e1" if op == ("e", 1) else f"x{op[1]}" if op[0] == "x"
                  else f"n_in{op[1]}") for op, k in ops.items()}
    lane_nodes = [sorted({s[2] for s in row if s}) for row in sch.slots]
    cw = max(1, (sch.latency_cycles + 1).bit_length())
    v = ["`timescale 1ns / 1ps",
         f"// {P}_controller.v: {fx.arith.name} controller, generated by `nanoscan export-hdl` from {source_name}.",
         "// Verilog-2005, no vendor IP. Bit-identical to `nanoscan export-c --arith q31` (same rows, same",
         "// rounding: rnd(a, f) = (a + 2^(f-1)) >>> f, nearest with ties toward +infinity).",
         f"// Latency: out_valid is high for one cycle, {sch.latency_cycles} rising edges after the edge that sampled",
         f"// sample_valid high ({sch.latency_cycles / clock_hz * 1e9:.1f} ns at {clock_hz / 1e6:g} MHz; "
         f"{sch.lanes} multiply-accumulate lanes).",
         "// Codes: rx, vx (ry, vy) are 16-bit ADC codes (the reference in sensor codes), ux, uy 16-bit DAC codes",
         f"// ({fx.lsb_in_v:.10g} V per code); ux, uy hold until the next result. sample_valid is ignored",
         "// until out_valid; a new sample may come on any cycle after it.",
         f"module {P}_controller (", "    input clk,", "    input rst,", "    input sample_valid,",
         "    input signed [15:0] rx, ry, vx, vy,", "    output reg out_valid,", "    output signed [15:0] ux, uy",
         ");", f"    localparam LAST = {max(sch.latency_cycles - 1, 0)};",
         "    reg signed [15:0] ux_r, uy_r;", "    assign ux = ux_r;", "    assign uy = uy_r;",
         "    reg busy;", f"    reg [{cw - 1}:0] cyc;", "    reg signed [16:0] e0, e1;"]
    v += [f"    reg signed [{ow - 1}:0] x{i};" for i in range(fx.n)]
    for nd in fx.nodes:
        w = ow if _direct(nd, fx) else _w(nd.bound)
        v.append(f"    reg signed [{w - 1}:0] n_{nd.name};" if nd.terms else
                 f"    wire signed [1:0] n_{nd.name} = 2'sd0;")
    v += ["    always @(posedge clk) begin", "        if (rst) begin busy <= 1'b0; cyc <= 0; end",
          "        else if (!busy && sample_valid) begin busy <= 1'b1; cyc <= 0; e0 <= rx - vx; e1 <= ry - vy; end",
          "        else if (busy && cyc == LAST) busy <= 1'b0;", "        else if (busy) cyc <= cyc + 1'b1;", "    end"]
    for lane in range(sch.lanes):
        names = {name: k for k, name in enumerate(lane_nodes[lane])}
        if names:
            v += _lane_rom(fx, sch, lane, names, opname) + _lane_pipe(fx, sch, lane, names)
    v += _final(fx, [])
    return "\n".join(v + ["endmodule", ""])


_TB = r"""// @P@_tb.v: replay @P@_vectors_codes.csv through @P@_controller (generated by nanoscan export-hdl).
//     iverilog -g2005 -o tb @P@_controller.v @P@_tb.v && vvp tb
// Each sample is presented with a one-cycle sample_valid after a gap of 0..3 cycles; PASS when every
// ux, uy equals the file's and out_valid came exactly @LAT@ edges after the sampling edge, once.
`timescale 1ns / 1ps
module @P@_tb;
    reg clk = 1'b0, rst = 1'b1, sample_valid = 1'b0;
    reg signed [15:0] rx, ry, vx, vy;
    wire out_valid;
    wire signed [15:0] ux, uy;
    integer fd, n, bad, lat, ok, k, gap, c, ex, ey, a0, a1, a2, a3;
    reg [8*64-1:0] header;
    @P@_controller dut (.clk(clk), .rst(rst), .sample_valid(sample_valid), .rx(rx), .ry(ry), .vx(vx), .vy(vy),
                        .out_valid(out_valid), .ux(ux), .uy(uy));
    always #4 clk = ~clk;
    initial begin
        fd = $fopen("@P@_vectors_codes.csv", "r");
        if (fd == 0) begin $display("cannot open @P@_vectors_codes.csv"); $finish; end
        ok = $fgets(header, fd);
        n = 0; bad = 0; lat = 0;
        repeat (3) @(posedge clk);
        rst <= 1'b0;
        while ($fscanf(fd, "%d,%d,%d,%d,%d,%d\n", a0, a1, a2, a3, ex, ey) == 6) begin
            gap = n % 4;
            repeat (gap) @(posedge clk);
            rx <= a0; ry <= a1; vx <= a2; vy <= a3; sample_valid <= 1'b1;
            @(posedge clk);
            sample_valid <= 1'b0;
            c = 0;
            while (!out_valid && c < 100000) begin @(posedge clk); #1; c = c + 1; end
            if (c != @LAT@) lat = lat + 1;
            if (ux !== ex[15:0] || uy !== ey[15:0]) begin
                if (bad < 5) $display("sample %0d: got %0d %0d, expected %0d %0d", n, ux, uy, ex, ey);
                bad = bad + 1;
            end
            @(posedge clk); #1;
            if (out_valid) lat = lat + 1;
            n = n + 1;
        end
        $display("%0d samples: %0d output mismatches, %0d latency errors (latency @LAT@ cycles)", n, bad, lat);
        if (n > 0 && bad == 0 && lat == 0) $display("PASS"); else $display("FAIL");
        $finish;
    end
endmodule
"""


def choose_lanes(fx, clock_hz: float) -> Schedule:
    """Return the schedule with the fewest lanes (1..MAX_LANES) finishing within 1 % of the sample
    period at ``clock_hz``, else the fastest one that finishes before the next sample.

    Raises
    ------
    ValueError
        The clock is too slow: even MAX_LANES lanes do not finish within one sample period.
    """
    period = clock_hz / fx.fs_hz
    best = None
    for lanes in range(1, MAX_LANES + 1):
        sch = schedule(fx, lanes)
        if sch.latency_cycles <= TARGET_FRACTION * period:
            return sch
        if best is None or sch.latency_cycles < best.latency_cycles:
            best = sch
    if best.latency_cycles + 1 > period:
        need = (best.latency_cycles + 1) * fx.fs_hz
        raise ArgumentError(f"clock_hz too slow for the latency: {best.latency_cycles} cycles per sample need at least "
                         f"{need:.6g} Hz at fs = {fx.fs_hz:g} Hz; got {clock_hz:g}")
    return best


def synth_resources(verilog_path, top: str, *, timeout_s: float = 900.0) -> dict | None:
    """Return {"DSP48E1", "LUT", "FF", "CARRY4", "tool"} from ``yosys synth_xilinx -family xc7``, or None
    when yosys is not installed."""
    exe = shutil.which("yosys")
    if exe is None:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        stat = Path(tmp) / "stat.txt"
        script = f"read_verilog {verilog_path}; synth_xilinx -family xc7 -top {top}; tee -q -o {stat} stat"
        subprocess.run([exe, "-q", "-p", script], check=True, capture_output=True, timeout=timeout_s)
        text = stat.read_text()
    cells = {m.group(1): int(m.group(2)) for m in re.finditer(r"^\s+(\w+)\s+(\d+)\s*$", text, re.M)}
    version = subprocess.run([exe, "-V"], capture_output=True, text=True).stdout.strip()
    return {"DSP48E1": cells.get("DSP48E1", 0),
            "LUT": sum(v for k, v in cells.items() if re.fullmatch(r"LUT\d", k)),
            "FF": sum(v for k, v in cells.items() if re.fullmatch(r"FD\w+", k)),
            "CARRY4": cells.get("CARRY4", 0), "tool": f"{version}: synth_xilinx -family xc7"}


@dataclass(frozen=True)
class HdlResult:
    """What ``export_hdl`` wrote and its figures."""

    verilog_path: Path
    json_path: Path
    vectors_path: Path
    testbench_path: Path
    prefix: str
    schedule: Schedule
    clock_hz: float
    resources: dict | None
    fixed: FixedRealization


def _hdl_json(fx, sch, clock_hz, resources, prefix, source_name, rep) -> dict:
    fits = None if resources is None else bool(resources["DSP48E1"] <= BUDGET["DSP48E1"] and
                                               resources["LUT"] <= BUDGET["LUT"])
    return {"format": "nanoscan.hdl/1", "top": f"{prefix}_controller", "source": source_name,
            "arith": fx.arith.name, "latency_cycles": sch.latency_cycles, "clock_hz": clock_hz,
            "latency_s": sch.latency_cycles / clock_hz, "sample_rate_hz": fx.fs_hz,
            "fraction_of_period": sch.latency_cycles * fx.fs_hz / clock_hz, "lanes": sch.lanes,
            "word_lengths": {"coefficient_bits": fx.arith.coef_bits, "state_bits": fx.arith.state_bits,
                             "accumulator_bits": fx.arith.acc_bits, "adc_bits": 16, "dac_bits": 16},
            "scales": {"adc_v_per_code": fx.lsb_in_v, "dac_v_per_code": fx.lsb_out_v,
                       "state_lsb": list(fx.state_lsb)},
            "output_limits_codes": {"x": [fx.u_min_code[0], fx.u_max_code[0]], "y": [fx.u_min_code[1], fx.u_max_code[1]]},
            "rounding": "nearest, ties toward +infinity: (a + 2^(f-1)) >>> f",
            "headroom_bits": [round(h, 3) for h in fx.headroom_bits],
            "sqnr_db": list(rep.sqnr_db), "fr_error": rep.fr_error,
            "resources": resources, "device": {"name": "xc7z010 (Zynq-7010)", **ZYNQ7010},
            "budget": BUDGET, "fits_budget": fits}


def hdl_files(prefix: str) -> dict:
    """Return ``{role: file name}`` of the files ``export_hdl`` writes for ``prefix``.

    Roles: ``v`` (the controller module), ``tb`` (its testbench), ``csv`` (the integer test
    vectors), ``json`` (latency, clock, word lengths, scales, resources).
    """
    return {"v": f"{prefix}_controller.v", "tb": f"{prefix}_tb.v", "csv": f"{prefix}_vectors_codes.csv",
            "json": f"{prefix}_hdl.json"}


def export_hdl(ctrl, out_dir, *, prefix: str = "ns_ctrl", clock_hz: float = 125e6, stage=None,
               antiwindup_hz: float = 10.0, vectors: int = 20000, synth: bool = True,
               source_name: str = "controller.json") -> HdlResult:
    """Return the ``HdlResult`` of writing ``prefix_controller.v``, ``prefix_tb.v``, ``prefix_vectors_codes.csv``
    and ``prefix_hdl.json`` into ``out_dir`` (as one set, after everything is generated and synthesized).

    Parameters
    ----------
    ctrl : nanoscan.formats.Controller
        Discrete controller at the stage's sample rate.
    out_dir : path
        Directory (created if missing).
    prefix : str
        Verilog identifier prefix (the top module is ``prefix_controller``).
    clock_hz : float
        Fabric clock [Hz], in [1e5, 1e9].
    stage : nanoscan.stage.Stage, optional
        Converters and output limits (default ``yong2009``).
    antiwindup_hz : float
        As ``realize`` [Hz].
    vectors : int
        Rows of ``prefix_vectors_codes.csv`` (1 .. 1e7).
    synth : bool
        Run yosys (when installed) for the resource figures.
    source_name : str
        The controller file named in the header.

    Returns
    -------
    HdlResult

    Raises
    ------
    ValueError
        A prefix that is not a Verilog identifier, a bad clock or vector count, a clock too
        slow for the latency, a word too short for a state's dynamic range.
    DesignError
        The controller cannot be scaled at q31.
    """
    check_hdl_prefix(prefix)
    if isinstance(clock_hz, bool) or not isinstance(clock_hz, (int, float)) or not 1e5 <= clock_hz <= 1e9:
        raise ArgumentError(f"clock_hz must be in [1e5, 1e9] Hz; got {clock_hz!r}")
    if isinstance(vectors, bool) or not isinstance(vectors, int) or not 1 <= vectors <= 10_000_000:
        raise ArgumentError(f"vectors must be an integer number of samples in [1, 1e7]; got {vectors!r}")
    stage = load_stage("yong2009") if stage is None else stage
    check_sample_rate(ctrl, stage)
    fx = fixed_realization(ctrl, stage, arith="q31", antiwindup_hz=antiwindup_hz)
    sch = choose_lanes(fx, float(clock_hz))
    rep = fixed_report(fx)
    verilog = generate_verilog(fx, prefix, sch, clock_hz=float(clock_hz), source_name=source_name)
    r, v = vector_codes(fx, vectors)
    U, _ = run_fixed(fx, r, v)
    csv = "rx,ry,vx,vy,ux,uy\n" + "".join(",".join(str(int(x)) for x in row) + "\n"
                                          for row in np.column_stack([r, v, U]).tolist())
    resources = None
    if synth:
        with tempfile.TemporaryDirectory() as tmp:
            vp = Path(tmp) / f"{prefix}_controller.v"
            vp.write_text(verilog)
            resources = synth_resources(vp, f"{prefix}_controller")
    meta = _hdl_json(fx, sch, float(clock_hz), resources, prefix, source_name, rep)
    names = hdl_files(prefix)
    tb = _TB.replace("@P@", prefix).replace("@LAT@", str(sch.latency_cycles))
    paths = write_file_set(out_dir, {names["v"]: verilog, names["tb"]: tb, names["csv"]: csv,
                                     names["json"]: json.dumps(meta, indent=2) + "\n"})
    return HdlResult(verilog_path=paths[names["v"]], json_path=paths[names["json"]], vectors_path=paths[names["csv"]],
                     testbench_path=paths[names["tb"]], prefix=prefix, schedule=sch, clock_hz=float(clock_hz),
                     resources=resources, fixed=fx)
