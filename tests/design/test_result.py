"""The report: what it prints about the search box, and the README that documents it."""

from __future__ import annotations

import re
from pathlib import Path

from elgain_opt.design.result import gain_box, gain_box_text
from elgain_opt.design.spec import _DEFAULT_GAIN_BOX, PerformanceSpec

README = (Path(__file__).resolve().parents[2] / "README.md").read_text()


def test_the_report_prints_the_search_box_and_marks_the_defaults(paper):
    text = paper.summary()
    assert "search box (spec.gains): K_P in [1, 100], K_I in [0.1, 1000], alpha1 in " \
           "[0.1, 500]" in text  # the shipped example gives its box: no default marked
    spec = PerformanceSpec(model="paper_2dof")
    line = gain_box_text(spec)
    for key, label in (("kp", "K_P"), ("ki", "K_I"), ("alpha1", "alpha1")):
        lo, hi = _DEFAULT_GAIN_BOX[key]
        assert f"{label} in [{lo:g}, {hi:g}] (default)" in line
        assert gain_box(spec)[key] == {"range": [lo, hi], "default": True}
    assert paper.to_dict()["gain_box"]["kp"] == {"range": [1.0, 100.0], "default": False}


def test_the_readme_documents_the_gain_box_defaults_the_code_uses():
    block = README.split("[spec.gains]", 1)[1].split("[spec.targets]", 1)[0]
    for key in ("kp", "ki", "alpha1"):
        line = next(ln for ln in block.splitlines() if ln.startswith(f"{key} ="))
        lo, hi = (float(v) for v in re.search(r"default[^\[]*\[([^,]+),\s*([^\]]+)\]",
                                              line).groups())
        assert (lo, hi) == _DEFAULT_GAIN_BOX[key]
