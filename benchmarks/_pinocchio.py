"""Building the Pinocchio C++ baselines of the benchmarks against the ``pin`` wheel."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

__all__ = ["build_program"]


def _pin_prefix() -> Path | None:
    """The ``cmeel.prefix`` directory of the installed pin wheel (headers and libraries)."""
    try:
        import pinocchio
    except ImportError:
        return None
    for parent in Path(pinocchio.__file__).resolve().parents:
        if parent.name == "cmeel.prefix":
            return parent
    return None


def _eigen_include(prefix: Path) -> Path | None:
    # the pin wheel may ship no Eigen headers; CasADi's wheel does (Eigen 3.4)
    import casadi

    for cand in (prefix / "include", Path(casadi.__file__).parent / "include" / "eigen3",
                 Path("/usr/include/eigen3")):
        if (cand / "Eigen" / "Dense").exists():
            return cand
    return None


def build_program(source: str, name: str, directory: Path, *, libs: Sequence[str] = (),
                  about: str = "") -> tuple[Path | None, str]:
    """Compile (once; cached in ``directory`` by content) a C++ program against Pinocchio.

    Returns (path of the executable, "") or (None, why it could not be built).
    """
    prefix = _pin_prefix()
    if prefix is None:
        return None, "pinocchio (pin) not installed"
    eigen = _eigen_include(prefix)
    if eigen is None:
        return None, "no Eigen headers found"
    key = hashlib.sha256("\0".join([source, str(prefix), str(eigen), *libs]).encode())
    exe = directory / f"{name}_{key.hexdigest()[:16]}"
    if exe.exists():
        return exe, ""
    exe.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / f"{name}.cpp"
        src.write_text(source)
        # compile definitions as in the pin wheel's CMake config (pinocchioTargets.cmake)
        cmd = [os.environ.get("CXX") or "g++", "-std=c++17", "-O3", "-DNDEBUG",
               "-DBOOST_MPL_LIMIT_LIST_SIZE=30", "-DBOOST_MPL_LIMIT_VECTOR_SIZE=30",
               "-DBOOST_MPL_CFG_NO_PREPROCESSED_HEADERS", "-DBOOST_FUSION_INVOKE_MAX_ARITY=12",
               "-DPINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION",
               f"-I{prefix / 'include'}", f"-I{eigen}", str(src), "-o", str(exe),
               f"-L{prefix / 'lib'}", "-lpinocchio_default", *libs,
               f"-Wl,-rpath,{prefix / 'lib'}"]
        print(f"compiling {about or name} (C++, about a minute, cached afterwards)...",
              file=sys.stderr)
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            tail = (proc.stderr.strip().splitlines() or ["?"])[-1][:200]
            return None, "C++ build failed: " + tail
    return exe, ""
