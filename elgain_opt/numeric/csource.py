"""Text transforms of CasADi-generated C shared by the code generators."""

from __future__ import annotations

import re

__all__ = ["static_helpers"]

_HELPER_DEFINITION = re.compile(
    r"^(?=(?:casadi_real|casadi_int|int|void)\b[\w\s\*]*\bcasadi_\w+\()", re.MULTILINE)


def static_helpers(source: str) -> str:
    """Make CasADi's auxiliary functions (``casadi_sq``, ``casadi_copy``, ...) static.

    CasADi (before its ``static_aux`` option) defines them with external linkage under a
    prefixed name: the documented C API would export ``PREFIX_api_sq``, and in a shared
    library (``-fPIC``) every call of a helper goes through the PLT, because an exported
    function may be interposed: the compiler can neither inline ``casadi_copy`` nor
    ``casadi_sq`` (a fifth of a compiled simulation horizon's instructions were such calls).
    CasADi's API functions start with ``CASADI_SYMBOL_EXPORT`` and its constant tables are
    already ``static``; neither is touched.
    """
    return _HELPER_DEFINITION.sub("static ", source)
