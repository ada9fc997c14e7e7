"""``nanoscan reproduce``: the paper end to end in one command."""
from __future__ import annotations


def _reproduce(args) -> int:
    from nanoscan.experiments.reproduce import reproduce

    m = reproduce(args.out, fast=args.fast, seed=args.seed, progress=not args.quiet)
    t = m.get("table1", {})
    if t:
        print("Table 1 (RMS error, nm)   " + "  ".join(f"{r:>14}" for r in ("40 Hz", "60 Hz", "100 Hz")))
        for loop in ("open_loop", "closed_loop"):
            ours = t[f"{loop}_nm"]
            ref = t["paper"][f"{loop}_nm"]
            print(f"  {loop.replace('_', ' '):<22} " + "  ".join(f"{ours[k]:6.1f} ({ref[k]:4.1f})" for k in ("40", "60", "100")))
        print("  (ours, with the paper's value in brackets)")
    print(f"report: {args.out}/report.html   metrics: {args.out}/metrics.json   runtime {m['runtime_s']:.1f} s")
    return 0


def register(sub) -> None:
    """Add ``reproduce`` to the CLI."""
    p = sub.add_parser("reproduce", help="run the paper's pipeline on yong2009 and write an HTML report",
                       description="Measure the FRF, identify, reduce, design with the paper's weights, scan at "
                                   "40/60/100 Hz open and closed loop, analyse noise; write report.html and metrics.json.")
    p.add_argument("--out", default="out/paper", help="output directory (default out/paper)")
    p.add_argument("--fast", action="store_true", help="shorter FRF and noise records (<= 15 s); the scans keep their 256 lines")
    p.add_argument("--seed", type=int, default=0, help="seed of every random source (default 0)")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.set_defaults(func=_reproduce)
