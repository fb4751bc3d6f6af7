"""Shared pieces of the CLI: the command result, JSON output, options and field names.

Fields are named one way on the command line: the option, and for the i-th entry of a list
``--kp (joint 2)`` (per-joint options) or ``--inertia (value 2)``; a part of ``--gains`` is
``--gains (alpha1)`` or ``--gains (kp, joint 2)``. The stages name the same fields the Python way
(``kp[1]``, ``alpha1``, ``locked_joints=['j2']``); :func:`cli_error` renders their messages in
the CLI's terms, so each stage validates once and both audiences read their own syntax.
"""

from __future__ import annotations

import json
import math
import re
import sys
import tempfile
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ValidationError, relabel
from ..parsing import numbers

__all__ = ["GAIN_PARTS", "PER_JOINT", "Output", "UsageError", "add_json_flag",
           "add_locked_joints_flag", "cli_error", "emit", "jsonable", "locked_joints",
           "model_from_args", "output_directory"]

#: Options with one entry per joint: their i-th entry is "(joint i+1)", others' "(value i+1)".
PER_JOINT = frozenset({"--kp", "--ki", "--kd", "--armature", "--reference", "--disturbance"})
#: Parts of a gains value that an option such as ``codegen --gains`` holds.
GAIN_PARTS = frozenset({"kp", "ki", "alpha0", "alpha1", "alpha"})
_PART = re.compile(r"^(--)?([A-Za-z_][\w-]*)(?:\[(\d+)\])?$")
_INDEXED = re.compile(r"(?<![\w\-\[.])(--)?([A-Za-z_][\w-]*)\[(\d+)\]")
_KWARG_LIST = re.compile(r"(?<![\w.])([a-z_]\w*)=\[([^\]]*)\]")


class UsageError(Exception):
    """An argparse usage error (exit code 2)."""


@dataclass
class Output:
    """What a command returns: data for ``--json``, text for people, and an exit code.

    ``exit_code`` 3 means the command ran but a certificate or specification does not hold;
    ``message`` is then printed on stderr in text mode and in JSON mode alike.
    """

    data: dict[str, Any]
    text: str
    exit_code: int = 0
    message: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


def jsonable(value: Any) -> Any:
    """Convert numpy/sympy values to plain JSON types; non-finite floats become null."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else None
    if value is None or isinstance(value, str):
        return value
    if hasattr(value, "to_dict"):
        return jsonable(value.to_dict())
    try:
        return float(value)
    except (TypeError, ValueError):
        return str(value)


def emit(out: Output, *, as_json: bool) -> int:
    if as_json:
        json.dump(jsonable(out.data), sys.stdout, indent=2, allow_nan=False)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(out.text.rstrip("\n") + "\n")
    if out.message:
        print(f"elgain: {out.message}", file=sys.stderr)
    return out.exit_code


def add_json_flag(parser) -> None:
    parser.add_argument("--json", action="store_true",
                        help="print one JSON object on stdout and nothing else there")


def output_directory(path: str | None, option: str = "--out") -> Path | None:
    """``--out DIR`` created and proved writable *before* a command does its work (exit 2)."""
    if path is None:
        return None
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as exc:
        raise ValidationError(option, "a directory that can be created and written", path,
                              hint=exc.strerror or str(exc)) from None
    return out


def add_locked_joints_flag(parser) -> None:
    """``--locked-joints a,b`` and ``--armature A``: URDF options of model loading (issue 8)."""
    parser.add_argument("--locked-joints", metavar="NAMES", default="",
                        help="URDF only: joints held fixed at 0 and folded in, comma-separated "
                             "(e.g. a gripper's finger joints, to make a tree a serial chain)")
    parser.add_argument("--armature", metavar="A[,A...]", default=None,
                        help="URDF only: reflected drive inertia per joint (rotor inertia times "
                             "gear ratio squared, kg m^2), one number or one per joint, added "
                             "to M's diagonal; it also certifies m_* (3.3)")


def model_from_args(args, attr: str = "model"):
    """Load ``args.<attr>`` with the URDF options of :func:`add_locked_joints_flag`."""
    from ..model.load import load_model  # the model stage (SymPy) loads when a command runs

    arm = getattr(args, "armature", None)
    armature = None if arm in (None, "") else numbers(arm, "--armature", check="nonnegative")
    return load_model(getattr(args, attr), locked_joints=locked_joints(args),
                      armature=armature)


def locked_joints(args) -> list[str] | None:
    """The names given to ``--locked-joints`` (None when none)."""
    names = [s.strip() for s in str(getattr(args, "locked_joints", "") or "").split(",")]
    return [s for s in names if s] or None


# ---- field names on the command line ------------------------------------------------------
def _option(name: str, index: str | None, options: Collection[str],
            gain_source: str | None) -> str | None:
    """The CLI name of the field ``name[index]``, or None when it is no option's."""
    opt = name if name.startswith("--") else "--" + name.replace("_", "-")
    if opt in options:
        if index is None:
            return opt
        return f"{opt} ({'joint' if opt in PER_JOINT else 'value'} {int(index) + 1})"
    if gain_source is not None and name in GAIN_PARTS:
        return (f"{gain_source} ({name})" if index is None
                else f"{gain_source} ({name}, joint {int(index) + 1})")
    return None


def cli_error(error: ValidationError, options: Collection[str],
              gain_source: str | None = None) -> ValidationError:
    """``error`` with its fields and hints in CLI syntax.

    Parameters
    ----------
    error : ValidationError
        As raised by a stage (``kp[1]``, ``alpha1``, ``locked_joints=['j2']``).
    options : collection of str
        The running command's option strings (``--kp``, ``--locked-joints``, ...).
    gain_source : str, optional
        The option that holds a whole gains value (``--gains``): its parts kp, ki, alpha0,
        alpha1 are named within it.

    Examples
    --------
    >>> e = ValidationError("kp[1]", "a positive number", -1.0, hint="raise kp[1]")
    >>> str(cli_error(e, {"--kp"}))
    '--kp (joint 2): expected a positive number, received -1.0 (raise --kp (joint 2))'
    """

    def field_name(name: str) -> str:
        parts = []
        for part in name.split(", "):
            m = _PART.match(part)
            new = m and _option((m.group(1) or "") + m.group(2), m.group(3), options, gain_source)
            parts.append(new or part)
        return ", ".join(parts)

    def indexed(m: re.Match) -> str:
        return _option((m.group(1) or "") + m.group(2), m.group(3), options,
                       gain_source) or m.group(0)

    def kwarg(m: re.Match) -> str:
        opt = "--" + m.group(1).replace("_", "-")
        if opt not in options:
            return m.group(0)
        values = [v.strip().strip("'\"") for v in m.group(2).split(",")]
        return f"{opt} {','.join(v for v in values if v)}"

    def hint(text: str) -> str:
        return _KWARG_LIST.sub(kwarg, _INDEXED.sub(indexed, text))

    return relabel(error, field_name, hint)
