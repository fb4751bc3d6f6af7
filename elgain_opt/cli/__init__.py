"""The ``elgain`` command line.

Each command lives in its own module of this package and exposes ``register(subparsers)``,
which adds an ``argparse`` sub-parser whose ``run`` default returns a :class:`Output`, and
``EXAMPLE``, the one command line its ``--help`` ends with. Modules
are discovered, so adding a command never edits this file. Ordering in ``--help`` follows each
module's ``ORDER``.

Exit codes (docs/architecture.md, "Exit codes"): 0 success; 2 bad input (one line on stderr
naming the field, no traceback); 3 a specification that cannot be met or a certificate that does
not hold; 1 anything else.
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import os
import pkgutil
import re
import sys
from collections.abc import Sequence

from .._version import __version__
from ..errors import CertificateFailed, SpecificationInfeasible, ValidationError
from ._common import Output, UsageError, cli_error, emit

__all__ = ["Output", "build_parser", "main"]


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors become :class:`UsageError` (exit 2, one line), which takes
    values that start with a minus sign ("-2*cos(t)", "-1,15") as values, and which suggests
    the command meant by a mistyped one."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", _Formatter)
        super().__init__(*args, **kwargs)
        # argparse takes "-2*cos(t)" for an unknown option unless it "looks like a negative
        # number"; no option of ours is "-" followed by anything but "-" or "h", so a single
        # dash followed by anything else is a value (an expression, a list, a number).
        self._negative_number_matcher = re.compile(r"^-(?!-)(?!h$).")

    def error(self, message: str) -> None:  # type: ignore[override]
        m = re.match(r"argument COMMAND: invalid choice: '([^']*)'", message)
        if m:
            commands = sorted(self._subcommands())
            close = difflib.get_close_matches(m.group(1), commands, n=1, cutoff=0.5)
            maybe = f" (did you mean '{close[0]}'?)" if close else ""
            raise UsageError(f"{self.format_usage().strip()}\n{self.prog}: error: unknown "
                             f"command '{m.group(1)}'{maybe}; commands: {', '.join(commands)}")
        raise UsageError(f"{self.prog}: {message}")

    def _subcommands(self) -> list[str]:
        return [c for a in self._actions if isinstance(a, argparse._SubParsersAction)
                for c in a.choices]


class _Formatter(argparse.HelpFormatter):
    """Wraps descriptions as usual but prints an epilog that starts with "example:" as is."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        if text.startswith("example:"):
            return "\n".join(indent + line for line in text.splitlines())
        return super()._fill_text(text, width, indent)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="elgain",
        description=(
            "Certified model-free PID gain design for robot manipulators (Euler-Lagrange "
            "systems): check a model, certify gains, simulate, reproduce the paper, design "
            "gains from a specification, and generate C code."
        ),
        epilog="Run 'elgain COMMAND --help' for a command's options. Exit codes: 0 success, "
               "2 bad input, 3 specification infeasible or certificate fails, 1 other errors.",
    )
    parser.add_argument("--version", action="version", version=f"elgain {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="show a traceback on unexpected errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    modules = []
    for info in pkgutil.iter_modules(__path__):
        if info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"{__name__}.{info.name}")
        if hasattr(mod, "register"):
            modules.append(mod)
    for mod in sorted(modules, key=lambda m: (getattr(m, "ORDER", 100), m.__name__)):
        before = set(sub.choices)
        mod.register(sub)
        example = getattr(mod, "EXAMPLE", None)  # a test requires one of every command
        for name in set(sub.choices) - before:  # each command's help ends with its example
            sub.choices[name].epilog = None if example is None else f"example:\n  {example}"
    for command in sub.choices.values():
        # the command's option strings, so that errors name fields as its options (cli_error)
        command.set_defaults(cli_options=frozenset(
            s for action in command._actions for s in action.option_strings))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``elgain`` console script; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    args = None
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if not getattr(args, "run", None):
            parser.print_help()
            return 2
        out = args.run(args)
        return emit(out, as_json=getattr(args, "json", False))
    except UsageError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    except ValidationError as exc:
        if args is not None:
            exc = cli_error(exc, getattr(args, "cli_options", ()),
                            getattr(args, "gain_source", None))
        print(f"elgain: error: {exc}", file=sys.stderr)
        return 2
    except (SpecificationInfeasible, CertificateFailed) as exc:
        print(f"elgain: {exc}", file=sys.stderr)
        return 3
    except BrokenPipeError:  # e.g. piped into `head`: not an error of ours
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return 0
    except KeyboardInterrupt:
        print("elgain: interrupted", file=sys.stderr)
        return 1
    except Exception as exc:  # the CLI's last line of defence: one line, exit 1
        if debug:
            raise
        print(f"elgain: internal error: {type(exc).__name__}: {exc} "
              "(rerun with --debug for a traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
