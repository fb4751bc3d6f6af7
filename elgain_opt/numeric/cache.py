"""Caches of the numeric layer: numeric models in memory, compiled libraries on disk.

Deriving a model's CasADi functions takes from milliseconds (2 DOF) to a fraction of a second
(7 links), compiling their C a second or more; neither is repeated for the same content.

* In memory: :func:`memoized` keeps objects by a key (the numeric layer uses the model's
  ``fingerprint`` and its options) for the life of the process.
* On disk: :func:`compiled_library` compiles C sources into a shared library stored under
  ``cache_dir() / <sha256 of sources + compiler + flags>``, so the same content is compiled
  once per machine.

The disk cache lives in ``$ELGAIN_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/elgain_opt``
(``~/.cache/elgain_opt`` by default). :func:`clear_cache` empties both; ``elgain cache --clear``
does the same from the shell.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import threading
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

from ..errors import ValidationError

__all__ = [
    "CompilerError",
    "cache_dir",
    "cache_info",
    "clear_cache",
    "compiled_library",
    "find_compiler",
    "memoized",
]

T = TypeVar("T")

_MEMORY: dict[Any, Any] = {}
_LOCK = threading.Lock()


class CompilerError(RuntimeError):
    """The C compiler rejected generated code (a bug in code generation, not user input)."""


def cache_dir() -> Path:
    """Directory of the on-disk cache (not created here).

    ``$ELGAIN_CACHE_DIR`` if set and non-empty, else ``$XDG_CACHE_HOME/elgain_opt``, else
    ``~/.cache/elgain_opt``.
    """
    env = os.environ.get("ELGAIN_CACHE_DIR", "").strip()
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME", "").strip()
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "elgain_opt"


def memoized(key: Any, build: Callable[[], T]) -> T:
    """Return the object cached under ``key``, building (and caching) it on first use."""
    with _LOCK:
        if key in _MEMORY:
            return _MEMORY[key]
    value = build()  # built outside the lock: a derivation can take a while
    with _LOCK:
        return _MEMORY.setdefault(key, value)


def find_compiler() -> str | None:
    """Path of the C compiler (``$CC`` if set, else gcc, cc or clang), or None."""
    env = os.environ.get("CC", "").strip()
    candidates = [env] if env else ["gcc", "cc", "clang"]
    for name in candidates:
        path = shutil.which(name)
        if path:
            return path
    return None


def _compiler_identity(cc: str) -> str:
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30)
        return out.stdout.splitlines()[0] if out.stdout else cc
    except (OSError, subprocess.SubprocessError):
        return cc


def compiled_library(sources: Mapping[str, str], *, name: str,
                     flags: Sequence[str] = ("-std=c99", "-O2"),
                     compiler: str | None = None,
                     compile: Sequence[str] | None = None) -> Path:
    """Compile C sources into a shared library, or return the cached one with the same key.

    Parameters
    ----------
    sources : mapping of file name to C text
        All files (``.c`` and ``.h``) of the library; ``.c`` files are compiled.
    name : str
        Library base name (``lib<name>.so``).
    flags : sequence of str
        Compiler flags; ``-shared -fPIC`` are added.
    compiler : str, optional
        C compiler; default :func:`find_compiler`.
    compile : sequence of str, optional
        The ``.c`` files to compile (default: all of them); the others are only written, for
        sources that ``#include`` them.

    Returns
    -------
    pathlib.Path
        The shared library inside :func:`cache_dir`.

    Raises
    ------
    ValidationError
        If no C compiler is available or the cache directory cannot be written.
    CompilerError
        If the compiler rejects the sources.
    """
    cc = compiler or find_compiler()
    if cc is None:
        raise ValidationError("compiler", "a C compiler (gcc, cc or clang, or $CC)",
                              "none found on PATH", hint="install gcc")
    h = hashlib.sha256()
    h.update(_compiler_identity(cc).encode())
    h.update("\0".join(flags).encode())
    c_files = sorted(f for f in sources if f.endswith(".c")) if compile is None else list(compile)
    missing = [f for f in c_files if f not in sources]
    if missing:
        raise ValidationError("compile", "names of files among the sources", str(missing))
    h.update(("\0compile\0" + "\0".join(c_files)).encode())
    for fname in sorted(sources):
        h.update(b"\0" + fname.encode() + b"\0" + sources[fname].encode())
    key = h.hexdigest()[:32]
    root = cache_dir()
    final = root / key
    lib = final / f"lib{name}.so"
    if lib.exists():
        return lib
    try:
        root.mkdir(parents=True, exist_ok=True)
        work = Path(tempfile.mkdtemp(prefix=f".{key}-", dir=root))
    except OSError as exc:
        raise ValidationError("ELGAIN_CACHE_DIR", "a writable cache directory", str(root),
                              hint=str(exc)) from exc
    try:
        for fname, text in sources.items():
            (work / fname).write_text(text)
        cmd = [cc, *flags, "-shared", "-fPIC", "-o", str(work / lib.name), *c_files, "-lm"]
        proc = subprocess.run(cmd, cwd=work, capture_output=True, text=True, timeout=600)
        if proc.returncode != 0:
            raise CompilerError(f"{' '.join(cmd)} failed:\n{proc.stderr.strip()}")
        try:
            work.rename(final)  # atomic publish; a concurrent winner is as good as ours
        except OSError:
            if not lib.exists():
                raise
    finally:
        if work.exists():
            shutil.rmtree(work, ignore_errors=True)
    return lib


def clear_cache(*, memory: bool = True, disk: bool = True) -> dict[str, Any]:
    """Empty the in-memory cache and/or the on-disk cache directory.

    Returns
    -------
    dict
        ``memory_entries`` and ``disk_entries`` removed, and ``directory``.
    """
    removed_mem = 0
    if memory:
        with _LOCK:
            removed_mem = len(_MEMORY)
            _MEMORY.clear()
    removed_disk = 0
    root = cache_dir()
    if disk and root.is_dir():
        for entry in root.iterdir():
            if entry.is_dir():
                shutil.rmtree(entry, ignore_errors=True)
            else:
                entry.unlink(missing_ok=True)
            removed_disk += 1
    return {"memory_entries": removed_mem, "disk_entries": removed_disk,
            "directory": str(root)}


def cache_info() -> dict[str, Any]:
    """Where the disk cache is, how many libraries and bytes it holds, and memory entries."""
    root = cache_dir()
    entries = [e for e in root.iterdir() if e.is_dir()] if root.is_dir() else []
    size = sum(f.stat().st_size for e in entries for f in e.rglob("*") if f.is_file())
    with _LOCK:
        mem = len(_MEMORY)
    return {"directory": str(root), "disk_entries": len(entries), "disk_bytes": size,
            "memory_entries": mem}
