"""Gains files (JSON, YAML): per-joint PID gains p = alpha K_P, i = alpha K_I, d = alpha."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from elgain_opt.design.gain_design import design
from elgain_opt.errors import ValidationError
from elgain_opt.gains import as_gains
from elgain_opt.outputs.export import gains_document, write_gains


@pytest.fixture(scope="module")
def result():
    return design(None, objective="paper")


@pytest.fixture(scope="module")
def files(result, tmp_path_factory):
    return write_gains(result, tmp_path_factory.mktemp("gains"))


def test_files_are_written_and_carry_the_same_document(files, result):
    pj, py = files
    assert pj.name == "gains.json" and py.name == "gains.yaml"
    doc_json = json.loads(pj.read_text())
    doc_yaml = yaml.safe_load(py.read_text())
    assert doc_json == doc_yaml == json.loads(json.dumps(gains_document(result)))


def test_standard_form_is_alpha_times_the_paper_form(files, result):
    doc = json.loads(files[0].read_text())
    g = result.gains
    joints = list(doc["joints"].items())
    assert [name for name, _ in joints] == ["q1", "q2"]
    for i, (_name, j) in enumerate(joints):
        assert j["p"] == pytest.approx(g.alpha * g.kp[i], rel=1e-15)
        assert j["i"] == pytest.approx(g.alpha * g.ki[i], rel=1e-15)
        assert j["d"] == pytest.approx(g.alpha, rel=1e-15)
        assert j["torque_limit"] == 40.0 and j["torque_rate_limit"] == 14.0
    assert doc["period_s"] == 1e-3
    pv = doc["provenance"]
    assert pv["objective"] == "paper" and pv["validation"]["all_limits_met"] is True
    assert pv["certificate"]["exact_verified"] is True


@pytest.mark.parametrize("which", [0, 1], ids=["json", "yaml"])
def test_read_back(files, result, which):
    """as_gains (the one gains parser) reads both files back to the designed gains."""
    assert as_gains(files[which]) == result.gains
    assert as_gains(str(files[which]), n=2) == result.gains


def test_read_rejects_inconsistent_forms(files, tmp_path):
    doc = json.loads(files[0].read_text())
    doc["joints"]["q2"]["p"] *= 1.01
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    with pytest.raises(ValidationError, match=r"bad\.json: joints\.q2\.p: expected"):
        as_gains(bad)


def test_unwritable_directory_names_out(result, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(ValidationError, match="--out"):
        write_gains(result, blocker / "sub")


def test_yaml_is_plain_data(files):
    text = files[1].read_text()
    assert "!!" not in text  # safe_dump: no python tags
    assert text.startswith("# elgain_opt gains file")
    assert np.isfinite(yaml.safe_load(text)["paper_form"]["alpha"])
