"""Shared pieces of the CLI: the command result, JSON output and argument parsing helpers."""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ValidationError

__all__ = ["Output", "UsageError", "add_json_flag", "add_locked_joints_flag", "emit", "float_list",
           "jsonable", "locked_joints", "model_from_args"]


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


def float_list(text: str, field: str, n: int | None = None) -> list[float]:
    """Parse '15,15' into floats, with a field-naming error on bad input."""
    parts = [p.strip() for p in str(text).split(",") if p.strip() != ""]
    out = []
    for i, p in enumerate(parts):
        try:
            out.append(float(p))
        except ValueError:
            raise ValidationError(f"{field}[{i}]", "a number", p) from None
    if not out:
        raise ValidationError(field, "a comma-separated list of numbers", text)
    if n is not None and len(out) != n:
        raise ValidationError(field, f"{n} comma-separated numbers", f"{len(out)} ({text})")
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
    from ..model.load import load_model

    arm = getattr(args, "armature", None)
    armature = None if arm in (None, "") else float_list(arm, "--armature")
    return load_model(getattr(args, attr), locked_joints=locked_joints(args),
                      armature=armature)


def locked_joints(args) -> list[str] | None:
    """The names given to ``--locked-joints`` (None when none)."""
    names = [s.strip() for s in str(getattr(args, "locked_joints", "") or "").split(",")]
    return [s for s in names if s] or None
