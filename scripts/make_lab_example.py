"""Write examples/lab/: a measured-style FRF and a time log of one stage of the random family.

    PYTHONPATH=src python scripts/make_lab_example.py [--out examples/lab]

Deterministic: the stage is ``nanoscan.stage.family.random_stage(STAGE_SEED)`` (73.1 kHz loop,
first modes 3840 Hz (y) and 4367 Hz (x)), measured with the simulator's random-noise FRF
experiment (``frf_experiment``, seed ``MEASURE_SEED``: sensor noise, 16-bit converters,
hysteresis and creep on), as a lab's analyzer would export it: 7 significant digits, the header
lines ``fs_hz``, ``units``, ``inputs``, ``outputs`` (docs/frf-format.md). The time log is a short
record of both inputs driven at once with band-limited noise (seed ``LOG_SEED``), 6 significant
digits, for ``nanoscan frf-from-logs``. ``lab.toml`` is written by hand, not by this script.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from nanoscan.formats import CHANNELS
from nanoscan.formats.frf_csv import INDEX
from nanoscan.ident.experiment import band_limited_noise, frf_experiment
from nanoscan.sim import simulate_drive
from nanoscan.stage.family import random_stage

STAGE_SEED = 5
MEASURE_SEED = 1
LOG_SEED = 2
FRF_SECONDS = 4.0            # 2 s per input
FRF_NPERSEG = 4096           # 17.8 Hz lines at 73.1 kHz: ~560 points from 10 Hz to 10 kHz
LOG_SAMPLES = 3000           # 41 ms at 73.1 kHz: a format example, not a measurement to design on


def _g(v: float, digits: int) -> str:
    return f"{v:.{digits}g}"


def frf_text(frf, stage) -> str:
    """Return the FRF CSV text (re/im and coherence, 7 significant digits) with the header lines."""
    lines = ["# nanoscan FRF, G_ab = v_a / u_b (docs/frf-format.md)",
             f"# measured on {stage.name} ({stage.description}), simulated; scripts/make_lab_example.py",
             f"# fs_hz: {stage.fs_hz!r}", '# units: "V/V"', '# inputs: ["u_x", "u_y"]', '# outputs: ["v_x", "v_y"]',
             f"# estimator: \"H1\"", f"# seed: {MEASURE_SEED}",
             "freq_hz," + ",".join(f"G_{ab}_re,G_{ab}_im" for ab in CHANNELS) + "," + ",".join(f"coh_{ab}" for ab in CHANNELS)]
    for k, f in enumerate(frf.freq_hz):
        cells = [_g(f, 9)]
        for ab in CHANNELS:
            g = frf.G[(k,) + INDEX[ab]]
            cells += [_g(g.real, 7), _g(g.imag, 7)]
        cells += [_g(frf.coherence[(k,) + INDEX[ab]], 5) for ab in CHANNELS]
        lines.append(",".join(cells))
    return "\n".join(lines) + "\n"


def log_text(stage) -> str:
    """Return the log CSV text t,u_x,u_y,v_x,v_y of both inputs driven at once."""
    rng = np.random.default_rng(LOG_SEED)
    u = np.column_stack([band_limited_noise(LOG_SAMPLES, stage.fs_hz, (10.0, 10e3), 0.03, rng) for _ in range(2)])
    sim = simulate_drive(stage, u, seed=LOG_SEED)
    t = np.arange(LOG_SAMPLES) / stage.fs_hz
    lines = [f"# time log of {stage.name}, both inputs driven with band-limited noise (seed {LOG_SEED}); "
             "scripts/make_lab_example.py", "t,u_x,u_y,v_x,v_y"]
    for k in range(LOG_SAMPLES):
        lines.append(",".join([_g(t[k], 12)] + [_g(x, 6) for x in (*sim.control[k], *sim.measured_v[k])]))
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "examples" / "lab"))
    out = Path(ap.parse_args().out)
    out.mkdir(parents=True, exist_ok=True)
    stage = random_stage(STAGE_SEED)
    frf = frf_experiment(stage, seconds=FRF_SECONDS, seed=MEASURE_SEED, nperseg=FRF_NPERSEG)
    (out / "measured.csv").write_text(frf_text(frf, stage), encoding="utf-8")
    (out / "log.csv").write_text(log_text(stage), encoding="utf-8")
    for name in ("measured.csv", "log.csv"):
        print(f"wrote {out / name} ({(out / name).stat().st_size / 1e3:.0f} kB)")


if __name__ == "__main__":
    main()
