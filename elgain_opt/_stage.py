"""Stage packages that are also their entry points.

``elgain_opt.certify``, ``elgain_opt.simulate`` and ``elgain_opt.design`` are the packages of
three stages of the data flow *and* the names of their jobs. Rather than bind a function over
the package (which made ``import elgain_opt.design as m`` yield a function), the package module
itself is made callable: ``eo.design(spec)`` calls ``elgain_opt.design.design(spec)``, and
``elgain_opt.design.gain_design`` stays a module whose submodules import normally.

The mechanism is the one the Python reference documents for customising a module's behaviour:
assigning ``__class__`` of the module object to a subclass of :class:`types.ModuleType`.
Exports load on first use (PEP 562), so importing one light submodule of a stage does not
import the stage's heavy ones.
"""

from __future__ import annotations

import importlib
import sys
import types
from collections.abc import Mapping
from typing import Any

__all__ = ["stage_package"]


class _StagePackage(types.ModuleType):
    """A stage package; calling it runs the stage's entry point (``__entry_point__``)."""

    __entry_point__: str

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return getattr(self, self.__entry_point__)(*args, **kwargs)


def stage_package(module_name: str, exports: Mapping[str, str],
                  entry_point: str | None = None) -> None:
    """Give the package ``module_name`` lazy exports and, optionally, an entry point.

    Parameters
    ----------
    module_name : str
        ``__name__`` of the stage package (already in :data:`sys.modules`).
    exports : mapping
        Exported name -> submodule (relative to the package) that defines it.
    entry_point : str, optional
        The exported function that calling the package runs.
    """
    module = sys.modules[module_name]

    def __getattr__(name: str) -> Any:
        if name in exports:
            value = getattr(importlib.import_module(f".{exports[name]}", module_name), name)
            setattr(module, name, value)
            return value
        raise AttributeError(f"module {module_name!r} has no attribute {name!r}")

    def __dir__() -> list[str]:
        return sorted(set(vars(module)) | set(exports))

    module.__getattr__ = __getattr__  # type: ignore[method-assign]
    module.__dir__ = __dir__  # type: ignore[method-assign]
    module.__all__ = sorted(exports)
    if entry_point is not None:
        module.__entry_point__ = entry_point
        module.__class__ = _StagePackage
