"""Gains of the model-free PID law (4.1)-(4.2): diagonal K_P, K_I and alpha = alpha0 + alpha1.

    tau = alpha (K_I eps + K_P e + edot) = alpha h,     eps' = e,     e = q_d - q.

:class:`PIDGains` validates at construction everything Section 4 assumes: K_P and K_I diagonal
and positive definite, K_P^2 > 2 K_I joint by joint (the condition stated with (4.2), which makes
eta of (4.20) positive), alpha0 > 0 and alpha1 > 0 (Theorem 2's split of alpha). The strict
inequality K_P,i^2 > 2 K_I,i is decided in exact rational arithmetic, so gains that pass here
never fail it by rounding later.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from .errors import Problems, ValidationError, relabel
from .parsing import number, split_list

__all__ = ["PIDGains", "StandardPID", "as_gains"]


class StandardPID(NamedTuple):
    """The same law in the usual parallel form tau_i = p_i e_i + i_i eps_i + d_i edot_i.

    From (4.2): p = alpha K_P, i = alpha K_I, d = alpha (one entry per joint).
    """

    p: np.ndarray
    i: np.ndarray
    d: np.ndarray


def _number(value: Any, field: str, problems: Problems) -> float | None:
    try:
        return number(value, field, "positive")
    except ValidationError as exc:
        problems.extend(exc)
        return None


def _diagonal(value: Any, field: str, problems: Problems) -> tuple[np.ndarray | None, bool]:
    """A vector, a square diagonal matrix or a scalar as a 1-D float array; and "was scalar"."""
    scalar = False
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        problems.add(field, "a vector of numbers or a diagonal matrix", value)
        return None, False
    if arr.ndim == 0:
        arr = arr.reshape(1).copy()
        scalar = True
    elif arr.ndim == 2:
        if arr.shape[0] != arr.shape[1]:
            problems.add(field, "a vector or a square diagonal matrix",
                         f"a {arr.shape[0]}x{arr.shape[1]} matrix")
            return None, False
        off = arr - np.diag(np.diag(arr))
        if np.any(off != 0) or not np.all(np.isfinite(off)):
            i, j = np.argwhere((off != 0) | ~np.isfinite(off))[0]
            problems.add(field, "a diagonal matrix (the law (4.2) needs diagonal gains)",
                         f"nonzero off-diagonal entry {float(arr[i, j])!r} at [{i}, {j}]")
            return None, False
        arr = np.diag(arr).copy()
    elif arr.ndim != 1:
        problems.add(field, "a vector or a square diagonal matrix",
                     f"an array of shape {arr.shape}")
        return None, False
    if arr.size == 0:
        problems.add(field, "at least one joint", "an empty list")
        return None, False
    ok = all([_number(float(x), f"{field}[{i}]", problems) is not None
              for i, x in enumerate(arr)])
    return (arr if ok else None), scalar


@dataclass(frozen=True, eq=False)
class PIDGains:
    """Diagonal gains K_P, K_I and alpha = alpha0 + alpha1 of the PID law (4.2).

    Parameters
    ----------
    kp, ki : array_like
        Diagonals of K_P and K_I: vectors of length n, or n x n matrices that must be
        diagonal; a scalar is broadcast to the other's length.
    alpha0 : float
        The lower bound of alpha in Theorem 2 (alpha0 > 0); it sets the disturbance
        attenuation through h^T w <= alpha0/2 |h|^2 + 1/(2 alpha0) |w|^2 (4.23).
    alpha1 : float
        The rest of alpha (alpha1 > 0).

    Raises
    ------
    ValidationError
        Naming every offending field (``kp[1]``, ``alpha0``, ...) at once; K_P,i^2 <= 2 K_I,i
        is reported for the joint i that fails it.

    Examples
    --------
    >>> g = PIDGains([15, 15], [15, 15], alpha0=2, alpha1=32)
    >>> g.n, g.alpha
    (2, 34.0)
    >>> g.standard_pid().p.tolist()
    [510.0, 510.0]
    """

    kp: np.ndarray
    ki: np.ndarray
    alpha0: float
    alpha1: float

    def __post_init__(self) -> None:
        problems = Problems()
        kp, kp_scalar = _diagonal(self.kp, "kp", problems)
        ki, ki_scalar = _diagonal(self.ki, "ki", problems)
        a0 = _number(self.alpha0, "alpha0", problems)
        a1 = _number(self.alpha1, "alpha1", problems)
        if kp is not None and ki is not None:
            if kp_scalar and not ki_scalar:
                kp = np.full(ki.size, kp[0])
            elif ki_scalar and not kp_scalar:
                ki = np.full(kp.size, ki[0])
            if kp.size != ki.size:
                problems.add("ki", f"{kp.size} entries, one per joint like kp",
                             f"{ki.size} entries")
            else:
                for i, (p, k) in enumerate(zip(kp, ki, strict=True)):
                    # Exact rationals: the strict inequality must not be decided by rounding.
                    if Fraction(float(p)) ** 2 <= 2 * Fraction(float(k)):
                        problems.add(
                            f"kp[{i}], ki[{i}]",
                            f"K_P^2 > 2 K_I at joint {i + 1} (condition of (4.2))",
                            f"kp^2 = {p * p:.6g} <= 2 ki = {2 * k:.6g}",
                            hint=f"raise kp[{i}] above {math.sqrt(2 * k):.6g} or lower ki[{i}]",
                        )
        problems.raise_if_any()
        # Reaching here means every field parsed (any None was recorded as a problem above).
        kp.setflags(write=False)  # type: ignore[union-attr]
        ki.setflags(write=False)  # type: ignore[union-attr]
        object.__setattr__(self, "kp", kp)
        object.__setattr__(self, "ki", ki)
        object.__setattr__(self, "alpha0", a0)
        object.__setattr__(self, "alpha1", a1)

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.kp.size)

    @property
    def alpha(self) -> float:
        """alpha = alpha0 + alpha1, the common weight of (4.2)."""
        return self.alpha0 + self.alpha1

    def standard_pid(self) -> StandardPID:
        """Per-joint parallel-form gains p = alpha K_P, i = alpha K_I, d = alpha."""
        a = self.alpha
        return StandardPID(a * self.kp, a * self.ki, np.full(self.n, a))

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready form; :func:`as_gains` reads it back."""
        return {"kp": self.kp.tolist(), "ki": self.ki.tolist(), "alpha0": self.alpha0,
                "alpha1": self.alpha1, "alpha": self.alpha}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PIDGains:
        """Gains from a mapping: :meth:`to_dict`'s form, a certificate's, ``design.json`` or a
        gains file's document (:func:`as_gains`, which every stage uses)."""
        if not isinstance(data, Mapping):
            raise ValidationError("gains", f"a mapping ({_MAPPING})", data)
        return as_gains(data)

    def _key(self) -> tuple:
        return (tuple(self.kp.tolist()), tuple(self.ki.tolist()), self.alpha0, self.alpha1)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, PIDGains) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def __repr__(self) -> str:
        return (f"PIDGains(kp={self.kp.tolist()}, ki={self.ki.tolist()}, "
                f"alpha0={self.alpha0!r}, alpha1={self.alpha1!r})")


# --------------------------------------------------------------------------------------------
# The one gains parser
# --------------------------------------------------------------------------------------------
_MAPPING = "kp, ki, alpha0, alpha1 (alpha optional)"
_KEYS = ("kp", "ki", "alpha0", "alpha1")
#: Suffixes read as gains files rather than as numbers.
GAINS_FILE_SUFFIXES = (".json", ".yaml", ".yml")
_FORMS = ("PIDGains, a mapping with kp, ki, alpha0, alpha1 (a certificate's, design.json's or "
          "a gains file's), a gains file (.json/.yaml), numbers 'KP,KI,ALPHA0,ALPHA1' or "
          "'kp1,..,kpn,ki1,..,kin,alpha0,alpha1', or (kp, ki, alpha0, alpha1)")


def as_gains(value: Any, n: int | None = None, field: str = "gains") -> PIDGains:
    """Gains K_P, K_I, alpha0, alpha1 of (4.2) from every form a user has, validated once.

    Parameters
    ----------
    value
        One of

        * :class:`PIDGains`, or an object holding one as ``.gains`` (a
          :class:`~elgain_opt.design.gain_design.GainDesign`, a
          :class:`~elgain_opt.certify.certificate.Certificate`, a ``ModelFreePID``);
        * a mapping: :meth:`PIDGains.to_dict`'s ``{kp, ki, alpha0, alpha1[, alpha]}`` (no
          other keys), a certificate's dict (its ``gains``), ``design.json`` (the output of
          ``elgain design --json``: its top-level kp, ki, alpha0, alpha1, alpha), or a gains
          file's document (``paper_form``, checked against the per-joint standard form
          ``joints.<name>.{p, i, d}``, p = alpha K_P, i = alpha K_I, d = alpha);
        * a path (:class:`~pathlib.Path`, or a string ending in .json, .yaml or .yml, or naming
          an existing file) of a JSON or YAML file holding one of those mappings;
        * a string of comma-separated numbers (or expressions of numbers): four,
          ``KP,KI,ALPHA0,ALPHA1`` with the same K_P and K_I on every joint, or 2m + 2,
          ``kp1,...,kpm,ki1,...,kim,alpha0,alpha1``, one K_P and K_I per joint;
        * a sequence ``(kp, ki, alpha0, alpha1)``, kp and ki a number or one per joint.

        A number given for kp or ki (not a one-entry list) stands for every joint when ``n`` is
        given. The standard form alone does not say how alpha splits into alpha0 + alpha1 (the
        certificate needs both), so it is checked, not read.
    n : int, optional
        The number of joints the gains must have (the model's).
    field : str
        Name of the whole input in errors (``"gains"``; the CLI passes ``"--gains"``).

    Returns
    -------
    PIDGains
        Checked as :class:`PIDGains` checks (finite, positive, K_P,i^2 > 2 K_I,i exactly).

    Raises
    ------
    ValidationError
        Naming the field: ``kp[1]``, ``alpha1``, ``paper_form.kp[0]``, ``joints.q1.p`` (within a
        file, prefixed by its path), or ``field`` for the input as a whole.

    Examples
    --------
    >>> as_gains("15,15,2,32", n=2)
    PIDGains(kp=[15.0, 15.0], ki=[15.0, 15.0], alpha0=2.0, alpha1=32.0)
    >>> as_gains({"kp": [15, 20], "ki": 15, "alpha0": 2, "alpha1": 32}).ki.tolist()
    [15.0, 15.0]
    >>> as_gains("15,20,15,15,2,32").kp.tolist()
    [15.0, 20.0]
    """
    if isinstance(value, PIDGains):
        gains = value
    elif isinstance(getattr(value, "gains", None), PIDGains):
        gains = value.gains
    elif isinstance(value, Mapping):
        gains = _from_mapping(value, n, field)
    elif isinstance(value, Path) or (isinstance(value, str) and _names_a_file(value)):
        gains = _from_file(Path(value), n, field)
    elif isinstance(value, str):
        gains = _from_text(value, n, field)
    elif isinstance(value, (tuple, list)):
        if len(value) != 4:
            raise ValidationError(field, "(kp, ki, alpha0, alpha1)",
                                  f"a sequence of {len(value)} items",
                                  hint="alpha0 and alpha1 both matter to the certificate "
                                       "(Theorem 2); alpha = alpha0 + alpha1")
        gains = _build(*value, n=n)
    else:
        raise ValidationError(field, _FORMS, type(value).__name__)
    if n is not None and gains.n != n:
        raise ValidationError(field, f"gains for {n} joints (the model's)",
                              f"gains for {gains.n} joint{'s' if gains.n != 1 else ''}")
    return gains


def _names_a_file(text: str) -> bool:
    return text.lower().endswith(GAINS_FILE_SUFFIXES) or Path(text).is_file()


def _build(kp: Any, ki: Any, alpha0: Any, alpha1: Any, n: int | None) -> PIDGains:
    """PIDGains, with a bare number for kp or ki standing for every one of n joints."""
    if n is not None:
        kp, ki = (np.full(n, v, dtype=object) if np.ndim(v) == 0 else v for v in (kp, ki))
    return PIDGains(kp, ki, alpha0, alpha1)


def _from_mapping(data: Mapping[str, Any], n: int | None, field: str) -> PIDGains:
    if "paper_form" in data:  # a gains file's document (elgain_opt.outputs.export)
        return _from_document(data, n)
    if "joints" in data:
        raise ValidationError("paper_form", f"the paper form ({_MAPPING}) beside joints",
                              "missing", hint="the per-joint p, i, d alone do not say alpha0 "
                                              "and alpha1, which the certificate needs")
    if isinstance(data.get("gains"), Mapping):  # a certificate's dict
        return _within("gains.", "gains", lambda: _from_mapping(data["gains"], n, "gains"))
    if "kp" in data and ("certificate" in data or "objective" in data):  # design.json
        data = {k: data[k] for k in (*_KEYS, "alpha") if k in data}
    missing = [k for k in _KEYS if k not in data]
    if missing:
        raise ValidationError(field, f"keys {', '.join(_KEYS)}", f"missing {', '.join(missing)}",
                              hint="alpha alone does not say alpha0 and alpha1, which the "
                                   "certificate needs (Theorem 2)" if "alpha" in data else None)
    extra = sorted(map(str, set(data) - {*_KEYS, "alpha"}))
    if extra:
        raise ValidationError(field, f"only keys {_MAPPING}", f"unknown {', '.join(extra)}")
    gains = _build(data["kp"], data["ki"], data["alpha0"], data["alpha1"], n)
    if "alpha" in data:
        try:
            alpha = float(data["alpha"])
        except (TypeError, ValueError):
            alpha = math.nan
        if not math.isclose(alpha, gains.alpha, rel_tol=1e-12, abs_tol=0.0):
            raise ValidationError("alpha", f"alpha0 + alpha1 = {gains.alpha!r}", data["alpha"])
    return gains


def _from_document(doc: Mapping[str, Any], n: int | None) -> PIDGains:
    """A gains file: its paper form, which the per-joint standard form must repeat."""
    pf = doc["paper_form"]
    if not isinstance(pf, Mapping):
        raise ValidationError("paper_form", f"a mapping with {_MAPPING}", pf)
    gains = _within("paper_form.", "paper_form", lambda: _from_mapping(pf, n, "paper_form"))
    joints = doc.get("joints")
    if not isinstance(joints, Mapping):
        raise ValidationError("joints", "a mapping joint name -> {p, i, d}", joints)
    if len(joints) != gains.n:
        raise ValidationError("joints", f"{gains.n} joints like paper_form", len(joints))
    std = gains.standard_pid()
    for i, (name, joint) in enumerate(joints.items()):
        for key, arr in (("p", std.p), ("i", std.i), ("d", std.d)):
            got = joint.get(key) if isinstance(joint, Mapping) else None
            try:
                ok = math.isclose(float(got), float(arr[i]), rel_tol=1e-12, abs_tol=0.0)
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise ValidationError(f"joints.{name}.{key}",
                                      f"{float(arr[i])!r} (= the paper form's)", got)
    return gains


def _from_file(path: Any, n: int | None, field: str) -> PIDGains:
    """A JSON or YAML file (gains file, design.json, a certificate, to_dict's form)."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValidationError(field, "a readable gains file (JSON or YAML)", str(path),
                              hint=exc.strerror or str(exc)) from None
    try:
        if path.suffix.lower() in (".yaml", ".yml"):
            import yaml  # deferred: only YAML files need it, and it is a large import

            try:
                doc = yaml.safe_load(text)
            except yaml.YAMLError as exc:
                raise ValueError(str(exc)) from None
        else:
            doc = json.loads(text)
    except ValueError as exc:  # json.JSONDecodeError is a ValueError
        raise ValidationError(field, "a JSON or YAML gains file", str(path),
                              hint=" ".join(str(exc).split())[:200]) from None
    if not isinstance(doc, Mapping):
        raise ValidationError(field, f"a file holding a mapping ({_MAPPING})", str(path))
    return _within(f"{path}: ", None, lambda: _from_mapping(doc, n, "gains"), each=False)


def _from_text(text: str, n: int | None, field: str) -> PIDGains:
    """'KP,KI,ALPHA0,ALPHA1' (every joint) or 'kp1,..,kpm,ki1,..,kim,alpha0,alpha1'."""
    parts = split_list(text) if text.strip() else []
    count = len(parts)
    m = (count - 2) // 2
    if count < 4 or count % 2 or (n is not None and m not in (1, n)):
        raise ValidationError(field, _text_forms(n), f"{count} numbers: {text}")
    names = ([f"kp[{i}]" for i in range(m)] + [f"ki[{i}]" for i in range(m)] if m > 1
             else ["kp", "ki"]) + ["alpha0", "alpha1"]
    problems = Problems()
    vals = [_text_number(part, name, problems) for name, part in zip(names, parts, strict=True)]
    problems.raise_if_any()
    if m == 1:
        return _build(vals[0], vals[1], vals[2], vals[3], n)
    return PIDGains(vals[:m], vals[m:2 * m], vals[-2], vals[-1])


def _text_number(part: str, name: str, problems: Problems) -> float | None:
    try:
        return number(part, name)
    except ValidationError as exc:
        try:
            return float(part)  # nan or inf: PIDGains reports it with the other problems
        except ValueError:
            problems.extend(exc)
            return None


def _text_forms(n: int | None) -> str:
    """What :func:`_from_text` takes, for its error message."""
    if n == 1:
        return "4 comma-separated numbers KP,KI,ALPHA0,ALPHA1"
    per = ("kp1,..,kpn,ki1,..,kin" if n is None or n > 3 else
           ",".join([f"kp{i + 1}" for i in range(n)] + [f"ki{i + 1}" for i in range(n)]))
    count = "comma-separated numbers" if n is None else f"4 or {2 * n + 2} comma-separated numbers"
    return f"{count}: KP,KI,ALPHA0,ALPHA1 (every joint) or {per},ALPHA0,ALPHA1 (per joint)"


def _within(prefix: str, whole: str | None, parse: Callable[[], PIDGains],
            each: bool = True) -> PIDGains:
    """Run ``parse``; its errors name their fields under ``prefix`` (a key, or a file when not
    ``each`` field of a list such as ``kp[0], ki[0]`` is prefixed), all but the field ``whole``
    that already names the part as a whole."""
    def rename(f: str) -> str:
        if f == whole:
            return f
        return ", ".join(prefix + part for part in f.split(", ")) if each else prefix + f

    try:
        return parse()
    except ValidationError as exc:
        raise relabel(exc, rename) from None
