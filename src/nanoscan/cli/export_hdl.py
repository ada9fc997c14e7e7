"""``nanoscan export-hdl``: a controller file in, synthesizable Verilog-2005 (q31, bit-identical to the C) out."""
from __future__ import annotations

from pathlib import Path

from nanoscan.cli.export_c import _run_dir
from nanoscan.formats import check_outputs
from nanoscan.errors import ArgumentError, DesignError
from nanoscan.formats.files import display

# The library is imported lazily, inside the command: `nanoscan --help` must not load numpy and scipy.


def register(subparsers) -> None:
    """Add the ``export-hdl`` subcommand."""
    p = subparsers.add_parser(
        "export-hdl",
        help="generate synthesizable Verilog-2005 (q31 fixed point, bit-identical to export-c --arith q31)",
        description="Write DIR/P_controller.v (top module P_controller), DIR/P_tb.v, DIR/P_vectors_codes.csv "
                    "(integer codes from the Python reference) and DIR/P_hdl.json (latency, clock, word lengths, "
                    "scales, yosys synth_xilinx resources for the Zynq-7010 when yosys is installed).",
    )
    p.add_argument("controller", help="controller file (nanoscan.controller/1 JSON)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--prefix", default="ns_ctrl", help="Verilog identifier prefix (default ns_ctrl)")
    p.add_argument("--clock-hz", type=float, default=125e6, help="fabric clock [Hz] (default 125e6)")
    p.add_argument("--stage", default="yong2009", help="stage preset or TOML file: converters and output limits")
    p.add_argument("--antiwindup-hz", type=float, default=10.0, help="as export-c (default 10 Hz)")
    p.add_argument("--vectors", type=int, default=20000, metavar="N", help="rows of P_vectors_codes.csv (default 20000)")
    p.add_argument("--no-synth", dest="synth", action="store_false", help="skip the yosys resource figures")
    p.set_defaults(func=_run, synth=True)


def _run(args) -> int:
    from nanoscan.formats import controller_json as ctl
    from nanoscan import stage as st
    from nanoscan.export.hdl import BUDGET, check_hdl_prefix, export_hdl

    check_hdl_prefix(args.prefix)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ArgumentError(f"--out must be a directory; got the existing file {out}")
    check_outputs((), inputs=[args.controller, args.stage], dirs={"--out": out})
    ctrl = ctl.load(args.controller)
    stage = st.load(args.stage)
    with _hdl_run_dir(out, args.prefix) as tmp:    # the file set and its manifest swapped in whole, as export-c
        try:
            res = export_hdl(ctrl, tmp, prefix=args.prefix, clock_hz=args.clock_hz, stage=stage,
                             antiwindup_hz=args.antiwindup_hz, vectors=args.vectors, synth=args.synth,
                             source_name=Path(args.controller).name)
        except DesignError as exc:                 # the controller cannot be realized: name its file
            raise DesignError(f"{display(args.controller)}: {exc}") from None
    sch = res.schedule
    print(f"wrote {out / res.verilog_path.name}, {res.testbench_path.name}, {res.vectors_path.name}, "
          f"{res.json_path.name}")
    print(f"latency {sch.latency_cycles} cycles = {sch.latency_cycles / res.clock_hz * 1e9:.1f} ns at "
          f"{res.clock_hz / 1e6:g} MHz ({100 * sch.latency_cycles * ctrl.fs_hz / res.clock_hz:.2f} % of the sample "
          f"period), {sch.lanes} multiply-accumulate lanes")
    r = res.resources
    if r is None and not args.synth:
        print("resource figures skipped (--no-synth)")
    elif r is None:
        print("yosys not found: no resource figures (install yosys, or see docs/deployment.md)")
    else:
        fits = r["DSP48E1"] <= BUDGET["DSP48E1"] and r["LUT"] <= BUDGET["LUT"]
        print(f"yosys synth_xilinx (xc7): {r['DSP48E1']} DSP48E1, {r['LUT']} LUT ({100 * r['LUT'] / 17600:.1f} % of "
              f"the Zynq-7010), {r['FF']} FF: {'within' if fits else 'beyond'} the budget of 40 DSP48E1 and 15 % LUT")
    print(f"check: iverilog -g2005 -o tb {res.verilog_path.name} {res.testbench_path.name} && vvp tb   (in {out})")
    return 0


class _hdl_run_dir(_run_dir):
    """``with _hdl_run_dir(out, prefix) as tmp``: export-c's output rules (``cli.export_c._run_dir``) for
    the HDL file set: one run with its ``.nanoscan-run.json`` manifest, swapped in whole; files an
    earlier export of another prefix (or export-c) wrote are kept, the user's own files carried over."""

    def __init__(self, out: Path, prefix: str):
        from nanoscan.export.hdl import hdl_files
        from nanoscan.formats.files import RUN_MANIFEST, run_set

        self.out, self.mine = out, set(hdl_files(prefix).values())
        self.manifest = RUN_MANIFEST
        self.rs = run_set(out, owned=tuple(sorted(self.mine)))
