"""export-hdl: Verilog-2005 simulated with Icarus Verilog against the Python reference's integer vectors."""
import json
import re
import shutil
import subprocess

import pytest

from nanoscan.export.hdl import BUDGET, choose_lanes, export_hdl, synth_resources
from nanoscan.export.fixed import fixed_realization

IVERILOG = shutil.which("iverilog")
needs_iverilog = pytest.mark.skipif(IVERILOG is None or shutil.which("vvp") is None,
                                    reason="iverilog not on PATH (.ci/run installs iverilog)")


def _simulate(res):
    d = res.verilog_path.parent
    subprocess.run([IVERILOG, "-g2005", "-Wall", "-o", "tb", res.verilog_path.name, res.testbench_path.name],
                   cwd=d, check=True, capture_output=True)
    return subprocess.run(["vvp", "-n", "tb"], cwd=d, capture_output=True, text=True, timeout=600).stdout


@pytest.fixture(scope="module")
def paper_hdl(paper_design, yong2009, tmp_path_factory):
    d = tmp_path_factory.mktemp("hdl")
    return export_hdl(paper_design.controller, d, prefix="hinf", stage=yong2009, vectors=4000, synth=False)


@needs_iverilog
def test_verilog_equals_the_reference_on_every_sample_with_exact_latency(paper_hdl):
    out = _simulate(paper_hdl)
    assert "4000 samples: 0 output mismatches, 0 latency errors" in out and "PASS" in out, out


def test_top_module_has_exactly_the_ports_of_the_issue(paper_hdl):
    text = paper_hdl.verilog_path.read_text()
    head = re.search(r"module hinf_controller \((.*?)\);", text, re.S).group(1)
    ports = [p.strip() for p in head.split("\n") if p.strip()]
    assert ports == ["input clk,", "input rst,", "input sample_valid,", "input signed [15:0] rx, ry, vx, vy,",
                     "output reg out_valid,", "output signed [15:0] ux, uy"]
    assert "always_ff" not in text and "logic" not in text          # Verilog-2005, not SystemVerilog


def test_json_records_latency_clock_words_and_scales(paper_hdl):
    meta = json.loads(paper_hdl.json_path.read_text())
    assert meta["latency_cycles"] == paper_hdl.schedule.latency_cycles <= 0.01 * 125e6 / 40000
    assert meta["clock_hz"] == 125e6 and meta["word_lengths"]["coefficient_bits"] == 32
    assert meta["scales"]["adc_v_per_code"] == 20.0 / 65536
    rows = paper_hdl.vectors_path.read_text().splitlines()
    assert rows[0] == "rx,ry,vx,vy,ux,uy" and len(rows) == 4001
    assert f"{meta['latency_cycles']} rising edges" in paper_hdl.verilog_path.read_text()


def test_bad_prefix_and_too_slow_clock_refused_and_nothing_written(paper_design, yong2009, tmp_path):
    for prefix in ("9x", "module", "a-b"):
        with pytest.raises(ValueError, match="prefix must"):
            export_hdl(paper_design.controller, tmp_path / "o", prefix=prefix, stage=yong2009, synth=False)
    with pytest.raises(ValueError, match=r"clock_hz too slow for the latency: \d+ cycles per sample need at least"):
        export_hdl(paper_design.controller, tmp_path / "o", clock_hz=2e5, stage=yong2009, synth=False)
    assert not (tmp_path / "o").exists()


def test_fewest_lanes_meeting_one_percent_of_the_period(paper_design, yong2009):
    fx = fixed_realization(paper_design.controller, yong2009)
    sch = choose_lanes(fx, 125e6)
    assert sch.latency_cycles <= 31.25
    from nanoscan.export.hdl import schedule
    assert sch.lanes == 1 or schedule(fx, sch.lanes - 1).latency_cycles > 31.25


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("yosys") is None, reason="yosys not on PATH (.ci/run installs yosys)")
def test_yosys_synth_xilinx_fits_half_the_dsps_and_15_percent_of_the_luts(paper_hdl):
    r = synth_resources(paper_hdl.verilog_path, "hinf_controller")
    assert 0 < r["DSP48E1"] <= BUDGET["DSP48E1"] and 0 < r["LUT"] <= BUDGET["LUT"] and r["FF"] > 0


def test_cli_export_hdl_one_line_errors(run_cli, tmp_path):
    from nanoscan.formats.controller_json import save
    from nanoscan.export import examples
    k = tmp_path / "k.json"
    save(examples.integral_notch(), k)
    for extra, needle in ((["--prefix", "9x"], "Verilog identifier"), (["--clock-hz", "2e5"], "too slow")):
        proc = run_cli("export-hdl", k, "--out", tmp_path / "o", "--no-synth", *extra)
        assert proc.returncode != 0 and needle in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()
    proc = run_cli("export-hdl", k, "--out", tmp_path / "o", "--no-synth", "--vectors", "200")
    assert proc.returncode == 0 and "latency" in proc.stdout
