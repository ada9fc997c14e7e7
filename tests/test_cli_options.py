"""Options that the chosen route would ignore, or that repeat, are refused naming them (issue 21 item 6)."""
import pytest

from _cli import run_nanoscan as run_cli


@pytest.mark.parametrize("argv, words", [
    (["design", "yong2009", "--weights", "paper", "--gm-db", "8"], "--gm-db applies to --weights auto only; "
                                                                    "got it with --weights paper"),
    (["design", "yong2009", "--pm-deg", "50"], "--pm-deg applies to --weights auto only"),
    (["design", "yong2009", "--weights", "paper", "--frf", "x.csv"], "--frf applies to --weights auto only"),
    (["design", "yong2009", "--method", "pi", "--robust", "f1=0.9:1.1"], "--robust applies to the H-infinity methods only"),
    (["design", "yong2009", "--method", "notch-pi", "--wu", "1e-3"], "--wu applies to the H-infinity methods only"),
    (["design", "yong2009", "--robust", "f1=0.9:1.1", "--wu", "1e-3"], "--wu is not used by --robust"),
    (["robust", "c.json", "--stage", "yong2009", "--parameters", ""], "--parameters: give at least one of f1_scale"),
    (["robust", "c.json", "--stage", "yong2009", "--parameters", "f1_scale,f1_scale"],
     "--parameters: f1_scale is given twice"),
])
def test_an_option_that_would_be_ignored_or_repeated_is_refused(tmp_path, paper_design, argv, words):
    from nanoscan.formats import controller_json
    controller_json.save(paper_design.controller, tmp_path / "c.json")
    argv = [a if a != "c.json" else str(tmp_path / "c.json") for a in argv]
    r = run_cli(*argv, "--out", str(tmp_path / "k.json")) if argv[0] == "design" else run_cli(*argv)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [f"nanoscan {argv[0]}: error: {r.stderr.split('error: ', 1)[1].strip()}"]
    assert words in r.stderr
    assert not (tmp_path / "k.json").exists()
