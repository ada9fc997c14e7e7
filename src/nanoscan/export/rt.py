"""Build and run the reference real-time loop (csrc/rt) from Python: tests, benchmarks, checks.

``build_rt(gen_dir, prefix, csrc_dir)`` compiles csrc/rt with the generated controller and
stage (``nanoscan export-c --sim-stage``) and the C core, with the same strict flags as the
exported code. ``RtLoop.replay(reference_v)`` runs the closed loop offline (no sleeping) and
returns the trajectories; ``RtLoop.run(seconds)`` runs it in real time and parses the
latency and compute-time percentiles it prints.
"""
from __future__ import annotations

import re
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from types import SimpleNamespace

import numpy as np

from nanoscan.export.exporter import export_c
from nanoscan.export.harness import STRICT_FLAGS, find_cc
from nanoscan.export.stagegen import generate_stage_c
from nanoscan.scan.metrics import scan_metrics
from nanoscan.scan.raster_scan import lead_in, make_raster
from nanoscan.sim.core import EFFECTS
from nanoscan.errors import ArgumentError, InputNotFoundError, ToolchainError


@dataclass(frozen=True)
class ReplayResult:
    """Closed-loop trajectories of a replay, (N, 2) each: true position [m], ADC [V], drive written [V],
    DAC value of the previous period [V], the dither added to the drive [V]; and (N,) the watchdog's
    latched fault code after each step (0: none, or no watchdog)."""

    position: np.ndarray
    measured_v: np.ndarray
    control: np.ndarray
    dac: np.ndarray
    dither: np.ndarray = None
    fault: np.ndarray = None

    def trip(self):
        """Return the first sample with a fault latched, or None."""
        k = np.flatnonzero(self.fault != 0) if self.fault is not None else np.array([])
        return int(k[0]) if k.size else None


@dataclass(frozen=True)
class ReplaySummary:
    """What a replay without trajectories printed: samples, the first fault (0: none) and its sample (-1: none)."""

    samples: int
    fault: int
    trip: int
    saturated: tuple


@dataclass(frozen=True)
class RtRun:
    """Percentiles [ns] printed by a real-time run, and how it was scheduled."""

    latency_ns: dict       # p50, p99, max
    compute_ns: dict
    work_ns: dict
    cycles: int
    overruns: int
    missed: int
    fifo: bool
    locked: bool
    stdout: str


@dataclass(frozen=True)
class RtLoop:
    """A compiled ``ns_rt_loop`` executable."""

    exe: Path

    def replay(self, reference_v, *, seed: int = 0, flags: int | None = None, delay: bool = True,
               dither_mv: float = 0.0, csv=None, clear_at: int | None = None, repeat: int = 1,
               trajectories: bool = True):
        """Return the ``ReplayResult`` of the closed loop over ``reference_v`` (N, 2) sensor volts.

        ``dither_mv``: the drift monitor's dither [mV rms] (``--dither-mv``); ``csv``: also write the
        drift monitor's CSV log there (``--csv``); ``clear_at``: call ``P_clear_fault`` before the
        step of that sample; ``repeat``: replay the reference this many times back to back.
        ``trajectories=False`` writes none and returns the :class:`ReplaySummary` the loop prints.
        """
        ref = np.ascontiguousarray(np.asarray(reference_v, dtype="<f8"))
        if ref.ndim != 2 or ref.shape[1] != 2:
            raise ArgumentError(f"reference_v must have shape (N, 2); got {ref.shape}")
        with tempfile.TemporaryDirectory() as td:
            fi, fo = Path(td) / "r.bin", Path(td) / "o.bin"
            ref.tofile(fi)
            cmd = [str(self.exe), "--replay", str(fi), "--seed", str(int(seed)), "--delay", "1" if delay else "0",
                   "--dither-mv", repr(float(dither_mv)), "--repeat", str(int(repeat))]
            cmd += ["--out", str(fo)] if trajectories else []
            cmd += ["--effects", str(int(flags))] if flags is not None else []
            cmd += ["--csv", str(csv)] if csv is not None else []
            cmd += ["--clear-at", str(int(clear_at))] if clear_at is not None else []
            p = subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=3600)
            if not trajectories:
                v = {m.group(1): int(m.group(2)) for m in re.finditer(r"(\w+)=(-?\d+)", p.stdout)}
                return ReplaySummary(samples=v["samples"], fault=v["fault"], trip=v["trip"],
                                     saturated=(v["saturated_x"], v["saturated_y"]))
            out = np.fromfile(fo, dtype="<f8").reshape(-1, 11)
        return ReplayResult(position=out[:, 0:2], measured_v=out[:, 2:4], control=out[:, 4:6], dac=out[:, 6:8],
                            dither=out[:, 8:10], fault=out[:, 10].astype(int))

    def run(self, seconds: float = 10.0, *, extra=()) -> RtRun:
        """Return the ``RtRun`` of a real-time run of ``seconds`` on the simulated backend."""
        p = subprocess.run([str(self.exe), "--seconds", repr(float(seconds)), *extra], check=True,
                           capture_output=True, text=True, timeout=seconds * 4 + 120)
        vals = {}
        for m in re.finditer(r"(\w+)=(-?\d+)", "\n".join(l for l in p.stdout.splitlines() if l.startswith("summary"))):
            vals[m.group(1)] = int(m.group(2))

        def grab(key):
            return {q: vals[f"{key}_{q}_ns"] for q in ("p50", "p99", "max")}

        return RtRun(latency_ns=grab("latency"), compute_ns=grab("compute"), work_ns=grab("work"),
                     cycles=vals["cycles"], overruns=vals["overruns"], missed=vals["missed"], fifo=bool(vals["fifo"]),
                     locked=bool(vals["locked"]), stdout=p.stdout)


def build_rt(gen_dir, prefix: str, csrc_dir, out_dir=None, *, opt: str = "-O2") -> RtLoop:
    """Return the ``RtLoop`` compiled from csrc/rt, the C core and the generated sources in ``gen_dir``."""
    cc = find_cc()
    if cc is None:
        raise ToolchainError("no C compiler found (set CC, or install gcc)")
    gen_dir, csrc_dir = Path(gen_dir), Path(csrc_dir)
    out_dir = Path(out_dir) if out_dir is not None else gen_dir
    for f in (gen_dir / f"{prefix}.c", gen_dir / f"{prefix}_stage.c", csrc_dir / "rt" / "ns_rt_loop.c"):
        if not f.exists():
            raise InputNotFoundError(f"{f} not found (export with --sim-stage; csrc_dir is the repository's csrc/)")
    srcs = [csrc_dir / "rt" / n for n in ("ns_rt_loop.c", "ns_rt_sim.c", "ns_rt_card.c")]
    srcs += sorted((csrc_dir / "src").glob("*.c"))
    srcs += [gen_dir / f"{prefix}.c", gen_dir / f"{prefix}_stage.c"]
    exe = out_dir / f"{prefix}_rt_loop"
    # the loop itself needs POSIX/GNU APIs (it defines _GNU_SOURCE); -pedantic stays off for it
    flags = [f for f in STRICT_FLAGS if f != "-pedantic"]
    cmd = [cc, *flags, opt, "-I", str(csrc_dir / "include"), "-I", str(csrc_dir / "rt"), "-I", str(gen_dir),
           f"-DNS_RT_PREFIX={prefix}", f"-DNS_RT_PREFIX_UPPER={prefix.upper()}",
           f'-DNS_RT_HEADER="{prefix}.h"', f'-DNS_RT_STAGE_HEADER="{prefix}_stage.h"',
           *map(str, srcs), "-o", str(exe), "-lm"]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise ToolchainError(f"building the RT loop failed:\n{' '.join(cmd)}\n{p.stderr}")
    return RtLoop(exe=exe)


def build_rt_on_plant(ctrl, design_stage, plant, out_dir, prefix: str, csrc_dir, *, single: bool = False,
                      watchdog: bool = True, safe_state: str = "ramp") -> RtLoop:
    """Return the ``RtLoop`` of ``ctrl`` exported for ``design_stage`` (watchdog thresholds, limits) run on ``plant``.

    The controller is exported as ``export-c --sim-stage`` would on the design stage; the
    simulated stage is then regenerated from ``plant`` (a drifted stage), its dither table
    still on the design stage's first X mode, as a lab's loop would run on a drifted stage.
    """
    out_dir = Path(out_dir)
    export_c(ctrl, out_dir, prefix=prefix, single=single, stage=design_stage, sim_stage=True, watchdog=watchdog,
             safe_state=safe_state)
    ss = generate_stage_c(plant, prefix, dither_f1_hz=design_stage.modes_of("x")[0].freq_hz)
    (out_dir / f"{prefix}_stage.h").write_text(ss.header)
    (out_dir / f"{prefix}_stage.c").write_text(ss.source)
    return build_rt(out_dir, prefix, csrc_dir)


@dataclass(frozen=True)
class ReplayScan:
    """A raster scan run through the compiled loop: its metrics and trajectories."""

    metrics: object          # nanoscan.scan.ScanMetrics
    replay: ReplayResult
    lead_in_samples: int


def replay_scan(loop: RtLoop, stage, *, rate_hz: float = 100.0, lines: int = 256, range_m: float = 10e-6,
                seed: int = 0, lead_in_s: float = 0.05) -> ReplayScan:
    """Return the ``ReplayScan`` of the raster ``nanoscan.scan.run_scan`` would scan, all effects on.

    The reference (lead-in from rest, then the raster) is built exactly as ``run_scan`` builds
    it; the loop runs the generated controller against the same C stage with the same seed,
    so the two differ only by the controller implementation.
    """
    r = make_raster(range_m=range_m, lines=lines, rate_hz=rate_hz, fs_hz=stage.fs_hz)
    pre = lead_in(r.reference[0], stage.fs_hz, lead_in_s)
    ref = np.vstack([pre, r.reference])
    sg = np.array([stage.sensor_gain("x"), stage.sensor_gain("y")])
    flags = (1 << len(EFFECTS)) - 1
    rep = loop.replay(ref / sg, seed=seed, flags=flags, delay=True)      # "delay" is among the effects
    k0 = pre.shape[0]
    m = scan_metrics(SimpleNamespace(position=rep.position[k0:], measured=rep.measured_v[k0:] * sg), r)
    return ReplayScan(metrics=m, replay=rep, lead_in_samples=k0)
