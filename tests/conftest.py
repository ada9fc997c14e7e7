"""Shared fixtures and the CI rules of the test suite.

- Expensive objects (the paper's designs, the yong2009 stage) are built once per session here.
- Under CI (``CI=true``) a test that skips because an oracle or a tool CI installs is missing
  (slycot, Chromium, Gwyddion) fails the run: CI must not go green on what it did not check.
- Hypothesis profiles: ``ci`` (2,000 examples a property, no deadline) under CI, ``dev``
  (100 examples) otherwise; ``HYPOTHESIS_PROFILE`` overrides.
"""
import os
import subprocess
import sys

import pytest
from _cli import run_nanoscan

IN_CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")

try:
    from hypothesis import HealthCheck, settings

    _checks = [HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much]
    settings.register_profile("ci", max_examples=2000, deadline=None, suppress_health_check=_checks)
    settings.register_profile("dev", max_examples=100, deadline=None, suppress_health_check=_checks)
    settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci" if IN_CI else "dev"))
except ImportError:  # hypothesis is a test extra; property tests importorskip it
    pass

# Skip reasons that CI must not accept: the words name what .ci/run installs.
_CI_REQUIRED = ("slycot", "chromium", "gwyddion", "nbclient", "iverilog", "yosys", "arm-none-eabi", "clang")
_ci_skips: list[str] = []


def pytest_runtest_logreport(report):
    if not (IN_CI and report.skipped):
        return
    reason = str(report.longrepr[2] if isinstance(report.longrepr, tuple) else report.longrepr)
    if any(word in reason.lower() for word in _CI_REQUIRED):
        _ci_skips.append(f"{report.nodeid}: {reason}")


def pytest_sessionfinish(session, exitstatus):
    if _ci_skips:
        print("\nCI=true: these tests skipped for want of what CI installs, which fails the run:", file=sys.stderr)
        for line in _ci_skips:
            print(f"  {line}", file=sys.stderr)
        session.exitstatus = 1


@pytest.fixture
def run_cli():
    """Run ``nanoscan ARGS`` as a user does (a subprocess); return CompletedProcess."""
    def run(*args, check=False, timeout=600):
        proc = run_nanoscan(*args, timeout=timeout)
        if check and proc.returncode != 0:
            raise AssertionError(f"nanoscan {' '.join(map(str, args))} failed ({proc.returncode}):\n{proc.stderr}")
        return proc
    return run


@pytest.fixture(scope="session")
def yong2009():
    """The built-in stage ``yong2009`` (immutable; shared by the whole session)."""
    from nanoscan.stage import load

    return load("yong2009")


@pytest.fixture(scope="session")
def paper_design(yong2009):
    """``design_stage(yong2009, weights="paper")``: the paper's H-infinity design, built once."""
    from nanoscan.design import design_stage

    return design_stage(yong2009, weights="paper", method="hinf")


@pytest.fixture(scope="session")
def paper_hinf_x():
    """The X-axis H-infinity design on Eq. (2) with the paper's weights and W_u = 1e-3, built once."""
    from nanoscan import paper
    from nanoscan.design import hinf_axis

    return hinf_axis(paper.gxx(), "paper", axis="x", wu=1e-3)
