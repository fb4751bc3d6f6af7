"""docs/architecture.md stays true: its CLI JSON keys are the commands' real --json keys, every
command has its section, and its Python names are elgain_opt.__all__."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

import elgain_opt
from elgain_opt.cli import build_parser, main

DOC = (Path(__file__).resolve().parents[1] / "docs" / "architecture.md").read_text()
COMMANDS = set(next(a for a in build_parser()._actions
                    if a.__class__.__name__ == "_SubParsersAction").choices)
GAINS = ["--kp", "15,15", "--ki", "15,15", "--alpha0", "2", "--alpha1", "32"]


def test_every_command_has_a_section_with_keys(cli_documented_keys):
    assert set(cli_documented_keys) == COMMANDS
    assert all(cli_documented_keys[c] for c in COMMANDS)


@pytest.mark.parametrize(("command", "argv"), [
    ("check-model", ["paper_2dof"]),
    ("certify", [*GAINS, "--model", "paper_2dof", "--w-bound", "20"]),
    ("certify", [*GAINS, "--no-sdp", "--model", "paper_2dof"]),
    ("simulate", [*GAINS, "--duration", "1", "--out", "{tmp}"]),
    ("simulate", ["--controller", "pid-ctc", "--omega-c", "3", "--duration", "0.5"]),
    ("codegen", ["paper_2dof", "--out", "{tmp}", "--gains", "15,15,2,32", "--no-verify"]),
    ("cache", []),
], ids=["check-model", "certify", "certify-no-sdp", "simulate", "simulate-pid-ctc", "codegen",
        "cache"])
def test_documented_json_keys_are_the_real_ones(command, argv, tmp_path, capsys,
                                                json_contract):
    code = main([command, *[a.replace("{tmp}", str(tmp_path)) for a in argv], "--json"])
    out = capsys.readouterr().out
    assert code == 0
    json_contract(command, json.loads(out))


def test_the_python_names_are_the_public_api():
    table = DOC.split("\n## Python names", 1)[1].split("\n### ", 1)[0]
    names = {n for row in table.splitlines() if row.startswith("| `")
             for n in re.findall(r"`([A-Za-z_]\w*)`", row.split("|")[1])}
    assert names == set(elgain_opt.__all__)


def test_the_exit_codes_are_the_readmes():
    codes = re.findall(r"^\| ([0-3]) \|", DOC.split("### Exit codes", 1)[1], re.M)
    assert codes == ["0", "2", "3", "1"]
