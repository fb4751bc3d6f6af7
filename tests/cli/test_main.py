"""``elgain`` itself (elgain_opt.cli.main): usage, suggestions, help, exit codes."""

from __future__ import annotations

import shlex

import pytest

from elgain_opt.cli import build_parser, main

COMMANDS = sorted(next(a for a in build_parser()._actions
                       if a.__class__.__name__ == "_SubParsersAction").choices)


@pytest.mark.parametrize(("typed", "meant"), [("desing", "design"), ("simulat", "simulate"),
                                              ("reproduce", "reproduce-paper"),
                                              ("check_model", "check-model")])
def test_unknown_command_prints_usage_and_a_suggestion(capsys, typed, meant):
    assert main([typed]) == 2
    out, err = capsys.readouterr()
    usage, message = err.strip().splitlines()
    assert out == "" and usage.startswith("usage: elgain")
    assert message == (f"elgain: error: unknown command '{typed}' (did you mean '{meant}'?); "
                       f"commands: {', '.join(COMMANDS)}")


def test_unknown_command_without_a_close_one(capsys):
    assert main(["xyzzy"]) == 2
    err = capsys.readouterr().err
    assert "unknown command 'xyzzy'; commands: " in err and "did you mean" not in err


@pytest.mark.parametrize("command", COMMANDS)
def test_each_help_ends_with_one_example_that_parses(capsys, command):
    with pytest.raises(SystemExit):
        main([command, "--help"])
    help_text = capsys.readouterr().out.rstrip()
    head, example = help_text.rsplit("\nexample:\n", 1)
    assert "example:" not in head and "\n" not in example.strip()
    argv = shlex.split(example.strip())
    assert argv[:2] == ["elgain", command]
    args = build_parser().parse_args(argv[1:])  # the example is a valid command line
    assert args.command == command
