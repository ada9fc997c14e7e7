"""Table 1 of the simulated yong2009 stage as its two calibrated figures vary.

The two calibrated assumptions of the preset (docs/calibration.md): the rotation of the
first-mode pair (its cross gains, `--scale` multiplies every cross-path modal gain) and the
sensor noise density (`--noise` in pm/rtHz). Prints the open- and closed-loop Table 1 next to
the paper's, for a controller designed on the nominal stage (`nanoscan design yong2009`).

Run: python scripts/calibrate_yong2009.py CONTROLLER.json [--scale 1.0 0.8] [--noise 32]
"""
import argparse
import dataclasses

import nanoscan.stage as st
from nanoscan.formats import controller_json as C
from nanoscan import paper
from nanoscan.scan import run_scan


def variant(stage, scale, noise_m_per_rthz):
    modes = tuple(dataclasses.replace(m, gain=((m.gain[0][0], scale * m.gain[0][1]),
                                                (scale * m.gain[1][0], m.gain[1][1]))) for m in stage.modes)
    axes = {ax: dataclasses.replace(a, sensor=dataclasses.replace(a.sensor, noise_m_per_rthz=noise_m_per_rthz))
            for ax, a in stage.axes.items()}
    return dataclasses.replace(stage, modes=modes, axes=axes)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("controller")
    ap.add_argument("--scale", type=float, nargs="+", default=[1.0])
    ap.add_argument("--noise", type=float, nargs="+", default=[None])
    ap.add_argument("--lines", type=int, default=256)
    args = ap.parse_args()
    base = st.load("yong2009")
    K = C.load(args.controller)
    print("paper: OL " + " ".join(f"{paper.TABLE1_OPEN_LOOP_NM[r]:5.1f}" for r in (40, 60, 100))
          + " | CL " + " ".join(f"{paper.TABLE1_CLOSED_LOOP_NM[r]:5.1f}" for r in (40, 60, 100)))
    for scale in args.scale:
        for noise in args.noise:
            n = base.axes["y"].sensor.noise_m_per_rthz if noise is None else noise * 1e-12
            stage = variant(base, scale, n)
            row = {}
            for loop, k in (("OL", None), ("CL", K)):
                row[loop] = [run_scan(stage, k, rate_hz=r, lines=args.lines, range_m=10e-6, seed=0)
                             .metrics.y_line_rms_measured * 1e9 for r in (40, 60, 100)]
            print(f"scale {scale:4.2f} noise {n * 1e12:5.1f} pm/rtHz: OL " + " ".join(f"{v:5.1f}" for v in row["OL"])
                  + " | CL " + " ".join(f"{v:5.1f}" for v in row["CL"]))


if __name__ == "__main__":
    main()
