"""The README stays true: its Python tour runs, its quick start and CLI table name real things."""

import re
import runpy
from pathlib import Path

from elgain_opt.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def test_python_tour_runs(tmp_path, monkeypatch, capsys):
    """From any directory (not the repository's root): the tour uses only installed files."""
    block = re.findall(r"```python\n(.*?)```", README, re.S)[0]
    script = tmp_path / "tour.py"
    script.write_text(block)
    monkeypatch.chdir(tmp_path)
    runpy.run_path(str(script), run_name="__main__")
    assert "0.1541" in capsys.readouterr().out


def test_quick_start_has_the_two_commands_and_ci_runs_the_test_one():
    start = README.split("## Quick start", 1)[1].split("##", 1)[0]
    commands = re.findall(r"```\n(.*?)\n```", start, re.S)
    assert commands == ['pip install . && elgain design', 'pip install -e ".[test]" && pytest -q']
    assert commands[1] in (ROOT / ".ci" / "run").read_text()


def test_every_cli_command_in_the_table_exists():
    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    named = set(re.findall(r"\| `elgain ([a-z-]+)", README))
    assert named and named <= set(sub.choices)
    assert set(sub.choices) <= named  # and every command is documented
