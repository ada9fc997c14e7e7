"""The figures in docs/ are what the tool computes now (issue 19 item 7; ``scripts/docs_figures.py``).

Every generated region (``<!-- figures:NAME -->`` ... ``<!-- /figures -->``) is recomputed and
compared with the doc at the doc's own rounding: a printed ``2.09`` must stand for the fresh value
(|value - 2.09| <= 0.005). Regions whose runs are slow are slow-marked. ``make docs-figures``
rewrites them after a change that moves a figure.
"""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load_script():
    spec = importlib.util.spec_from_file_location("docs_figures", ROOT / "scripts" / "docs_figures.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["docs_figures"] = mod
    spec.loader.exec_module(mod)
    return mod


df = _load_script()


def test_every_region_in_docs_has_a_generator_and_every_generator_a_region():
    found = {}
    for path in sorted((ROOT / "docs").glob("*.md")):
        text = path.read_text()
        assert text.count("<!-- figures:") == text.count("<!-- /figures -->"), f"{path.name}: unbalanced markers"
        for name in df.regions(path):
            assert name not in found, f"region {name} in both {found.get(name)} and {path.name}"
            found[name] = path.name
    assert found == {name: e.doc for name, e in df.FIGURES.items()}


def _figure(template_values):
    t = df.Text()
    return df.Figure(template_values[0].format(*[t(v, f) for v, f in template_values[1]]), t)


@pytest.mark.parametrize("printed,fmt,half", [("2.09", ".2f", 0.005), ("3037", ".0f", 0.5), ("2.1", ".3g", 0.005),
                                              ("0.749", ".3g", 0.0005), ("1.5e-06", ".2g", 5e-8), ("12", ".0f", 0.5)])
def test_half_unit_is_half_the_last_digit_the_format_keeps(printed, fmt, half):
    assert df.half_unit(printed, fmt) == pytest.approx(half, rel=1e-12)


def test_compare_accepts_a_figure_within_its_rounding_and_refuses_one_beyond():
    fig = _figure(("edge {} .. {} samples", [(-1.7994, ".3f"), (2.7155, ".3f")]))
    assert df.compare(fig, "edge -1.799 .. 2.716 samples") == []
    assert df.compare(fig, "edge -1.799 .. 2.715 samples") == []         # 2.7155 is within 2.715 +- 0.0005
    bad = df.compare(fig, "edge -1.799 .. 2.704 samples")                 # the issue-19 delay edge
    assert len(bad) == 1 and "2.704" in bad[0]
    assert df.compare(fig, "edge -1.799 .. 2.716 sample") != []           # the words must match too
    assert df.compare(fig, "edge -1.799 .. x samples") != []


def test_compare_does_not_check_a_timing():
    t = df.Text()
    fig = df.Figure(f"took {t(17.0, '.0f', check=False)} s, GM {t(6.336, '.2f')} dB", t)
    assert df.compare(fig, "took 300 s, GM 6.34 dB") == []
    assert df.compare(fig, "took 300 s, GM 6.41 dB") != []


def test_rewrite_replaces_only_the_named_region(tmp_path):
    doc = tmp_path / "x.md"
    doc.write_text("a\n<!-- figures:one -->\nold 1\n<!-- /figures -->\nb\n<!-- figures:two -->\nold 2\n<!-- /figures -->\n")
    assert df.rewrite(doc, "two", "new 2\n")
    assert doc.read_text() == "a\n<!-- figures:one -->\nold 1\n<!-- /figures -->\nb\n<!-- figures:two -->\nnew 2\n<!-- /figures -->\n"
    assert not df.rewrite(doc, "two", "new 2\n")
    with pytest.raises(KeyError, match="three"):
        df.rewrite(doc, "three", "x\n")


@pytest.mark.parametrize("name", [pytest.param(n, marks=[pytest.mark.slow] if e.slow else [])
                                  for n, e in df.FIGURES.items()])
def test_doc_figures_are_what_the_tool_computes_now(name):
    bad = df.check(name)
    assert not bad, f"docs/{df.FIGURES[name].doc} region {name} (regenerate: make docs-figures):\n" + "\n".join(bad)
