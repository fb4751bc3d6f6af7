"""Exceptions of elgain_opt.

Every error a user can cause by what they pass in is a :class:`ValidationError`, which
subclasses the builtin :class:`ValueError` (python-control's habit), names the field, says what
was expected and what was received, and, where it helps, what to do next. Several problems found
in one input are collected and reported together (:class:`Problems`).

The CLI maps these onto exit codes (docs/architecture.md, "Exit codes"): ``ValidationError``
-> 2, ``SpecificationInfeasible`` and ``CertificateFailed`` -> 3, anything else -> 1.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

__all__ = [
    "CertificateFailed",
    "ElgainError",
    "Problems",
    "SpecificationInfeasible",
    "UnsupportedExpression",
    "ValidationError",
    "relabel",
]


class ElgainError(Exception):
    """Base class of every exception raised on purpose by elgain_opt."""


def _short(value: object, limit: int = 120) -> str:
    text = repr(value) if not isinstance(value, str) else value
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


class ValidationError(ElgainError, ValueError):
    """Bad input: names the field, what was expected and what was received.

    Parameters
    ----------
    field : str
        Dotted path of the offending input, e.g. ``"model.kinetic"`` or ``"kp[1]"``.
    expected : str
        What a valid value looks like.
    received : object
        What was given (shortened for the message).
    hint : str, optional
        What to do next.
    """

    def __init__(self, field: str, expected: str, received: object, hint: str | None = None):
        self.field = field
        self.expected = expected
        self.received = received
        self.hint = hint
        msg = f"{field}: expected {expected}, received {_short(received)}"
        if hint:
            msg += f" ({hint})"
        super().__init__(msg)


class UnsupportedExpression(ValidationError):
    """A symbolic expression holds a node the numeric layer cannot translate."""


class ValidationErrors(ValidationError):
    """Several validation problems found in one input, reported together."""

    def __init__(self, problems: Iterable[ValidationError]):
        self.problems = list(problems)
        first = self.problems[0]
        ElgainError.__init__(self)
        self.field = first.field
        self.expected = first.expected
        self.received = first.received
        self.hint = first.hint
        self.args = ("; ".join(str(p) for p in self.problems),)

    def __str__(self) -> str:
        return self.args[0]


class Problems:
    """Collects validation problems so that one input's errors are reported at once.

    Examples
    --------
    >>> p = Problems()
    >>> p.add("kp[0]", "a positive number", -1.0)
    >>> p.raise_if_any()
    Traceback (most recent call last):
    ...
    elgain_opt.errors.ValidationError: kp[0]: expected a positive number, received -1.0
    """

    def __init__(self) -> None:
        self._items: list[ValidationError] = []

    def add(self, field: str, expected: str, received: object, hint: str | None = None) -> None:
        self._items.append(ValidationError(field, expected, received, hint))

    def extend(self, error: ValidationError) -> None:
        self._items.extend(getattr(error, "problems", [error]))

    def __bool__(self) -> bool:
        return bool(self._items)

    def raise_if_any(self) -> None:
        if len(self._items) == 1:
            raise self._items[0]
        if self._items:
            raise ValidationErrors(self._items)


def relabel(error: ValidationError, field: Callable[[str], str],
            hint: Callable[[str], str] | None = None) -> ValidationError:
    """The same problem(s) with every field renamed by ``field`` (and every hint by ``hint``).

    For a boundary that names fields its own way: a file prefixes its path, the CLI renders
    ``kp[1]`` as ``--kp (joint 2)``.
    """
    items = getattr(error, "problems", [error])
    new = [type(e)(field(e.field), e.expected, e.received,
                   hint(e.hint) if hint is not None and e.hint else e.hint) for e in items]
    return new[0] if len(new) == 1 else ValidationErrors(new)


class SpecificationInfeasible(ElgainError):
    """A performance specification no admissible gains meet (CLI exit code 3).

    Parameters
    ----------
    binding : str
        The limit or target that cannot be met, e.g. ``"torque_limit[0]"``.
    best : float
        The best value of that quantity reached by the search.
    limit : float
        The value the specification asks for.
    detail : str, optional
        Further explanation.
    """

    def __init__(self, binding: str, best: float, limit: float, detail: str = ""):
        self.binding = binding
        self.best = best
        self.limit = limit
        msg = f"specification cannot be met: {binding} needs {limit:.6g}, best reached {best:.6g}"
        if detail:
            msg += f"; {detail}"
        super().__init__(msg)


class CertificateFailed(ElgainError):
    """A certificate was requested to hold and does not (CLI exit code 3)."""
