"""``elgain robustness``: JSON keys, exit codes, files, a real multi-process Dask cluster, and
bad input naming the field (exit 2)."""

from __future__ import annotations

import csv
import json
import re

import pytest

from elgain_opt.cli import main
from elgain_opt.gains import PIDGains

GAINS = PIDGains([15, 15], [15, 15], 2, 32)

SPEC = """
[spec]
model = "paper_2dof"
reference = "paper"
duration = 0.5
period = 0.001
alpha0 = 2.0
[spec.limits]
torque = 40.0
torque_rate = {rate}
[spec.noise]
velocity_std = "sqrt(5e-3)"
[spec.disturbance]
expressions = ["0.5*sin(t)", "0.5*sin(2*t)"]
[spec.actuator]
delay_samples = {delay}
quantization = 131072
velocity = "difference"
[spec.friction]
viscous = {viscous}
coulomb = 0.5
[spec.uncertainty]
payload_mass = [0.0, 1.0]
payload_link = "{link}"
masses = 0.1
samples = {samples}
"""


def write_spec(tmp_path, name="spec.toml", rate=14.0, delay=1, viscous="0.3", link="tip",
               samples=6):
    p = tmp_path / name
    p.write_text(SPEC.format(rate=rate, delay=delay, viscous=viscous, link=link,
                             samples=samples))
    return p


def write_gains(tmp_path, gains=GAINS):
    std = gains.standard_pid()
    doc = {"paper_form": gains.to_dict(),
           "joints": {f"q{i + 1}": {"p": float(std.p[i]), "i": float(std.i[i]),
                                    "d": float(std.d[i])} for i in range(gains.n)}}
    p = tmp_path / "gains.json"
    p.write_text(json.dumps(doc))
    return p


def run_cli(capsys, *argv):
    code = main(list(map(str, argv)))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_json_keys_and_exit_0(tmp_path, capsys):
    code, out, err = run_cli(capsys, "robustness", write_spec(tmp_path), "--gains",
                             write_gains(tmp_path), "--json")
    assert code == 0, err
    data = json.loads(out)
    for key in ("runs", "all_limits_met", "fraction_limits_met", "worst",
                "fraction_bounds_held", "quantiles"):
        assert key in data
    assert data["runs"] == 11 and data["all_limits_met"] is True
    for q in ("x_inf", "torque", "torque_rate"):
        assert "scenario" in data["worst"][q] and "spec" in data["worst"][q]["scenario"]
    assert data["fraction_bounds_held"] == 1.0
    assert "robustness [" in err  # the progress bar


def test_json_keys_are_the_documented_ones(tmp_path, capsys, json_contract):
    code, out, err = run_cli(capsys, "robustness", write_spec(tmp_path, samples=2), "--gains",
                             "15,15,2,32", "--out", tmp_path / "o", "--json", "--quiet")
    assert code == 0, err
    json_contract("robustness", json.loads(out))


def test_a_broken_limit_exits_3_and_out_writes_everything(tmp_path, capsys):
    spec = write_spec(tmp_path, rate=1.0)
    out_dir = tmp_path / "r"
    code, out, err = run_cli(capsys, "robustness", spec, "--gains", write_gains(tmp_path),
                             "--runs", 8, "--out", out_dir, "--quiet")
    assert code == 3 and "limits broken in" in err and "spec.limits.torque_rate" in err
    names = {p.name for p in out_dir.iterdir()}
    assert {"hist_x_inf.png", "hist_torque.png", "hist_torque_rate.png", "runs.csv",
            "robustness.json", "worst_torque_rate.spec.json"} <= names
    with open(out_dir / "runs.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 8 and "torque_rate[1]" in rows[0]
    # the worst scenario's spec replays its run through the same command
    code, out, _ = run_cli(capsys, "robustness", out_dir / "worst_torque_rate.spec.json",
                           "--gains", write_gains(tmp_path), "--json", "--quiet")
    first = json.loads((out_dir / "robustness.json").read_text())
    again = json.loads(out)
    assert code == 3 and again["runs"] == 1
    assert again["worst"]["torque_rate"]["value"] == first["worst"]["torque_rate"]["value"]


def test_a_multi_process_dask_cluster_gives_the_same_runs(tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    spec, gains = write_spec(tmp_path, samples=10), write_gains(tmp_path)
    code, out, err = run_cli(capsys, "robustness", spec, "--gains", gains, "--json",
                             "--quiet")
    assert code == 0, err
    local = json.loads(out)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        code, out, err = run_cli(capsys, "robustness", spec, "--gains", gains, "--json",
                                 "--quiet", "--scheduler", cluster.scheduler_address)
    assert code == 0, err
    remote = json.loads(out)
    assert remote["settings"]["scheduler"] == cluster.scheduler_address
    assert remote["quantiles"] == local["quantiles"]
    assert remote["worst"] == local["worst"]


BAD = [
    (dict(link="gripper"), r"spec\.uncertainty\.payload_link: expected a link moved by the "
                           r"chain's joints"),
    (dict(delay=-1), r"spec\.actuator\.delay_samples: expected a whole number"),
    (dict(viscous="[0.1, 0.2, 0.3]"), r"spec\.friction\.viscous: expected one number or 2 "
                                       r"numbers \(one per joint\), received 3 numbers"),
]


@pytest.mark.parametrize("edit, message", BAD)
def test_bad_spec_exits_2_naming_the_field(tmp_path, capsys, edit, message):
    code, out, err = run_cli(capsys, "robustness", write_spec(tmp_path, **edit), "--gains",
                             write_gains(tmp_path))
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1
    assert re.search(message, err), err


def test_empty_range_and_bad_options_exit_2(tmp_path, capsys):
    spec = tmp_path / "empty.toml"
    spec.write_text(SPEC.format(rate=14.0, delay=0, viscous=0.3, link="tip", samples=2)
                    .replace("payload_mass = [0.0, 1.0]", "payload_mass = [1.0, 0.0]"))
    code, _, err = run_cli(capsys, "robustness", spec, "--gains", write_gains(tmp_path))
    assert code == 2 and "spec.uncertainty.payload_mass: expected a range [low, high] with " \
                         "low <= high" in err and "an empty range" in err
    code, _, err = run_cli(capsys, "robustness", write_spec(tmp_path), "--gains",
                           write_gains(tmp_path), "--runs", 0)
    assert code == 2 and err.startswith("elgain: error: --runs: expected a whole number >= 1")
    three = PIDGains([15, 15, 15], [15, 15, 15], 2, 32)
    code, _, err = run_cli(capsys, "robustness", write_spec(tmp_path), "--gains",
                           write_gains(tmp_path, three))
    assert code == 2 and err.startswith("elgain: error: --gains") and "2 joints" in err
