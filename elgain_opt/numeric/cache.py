"""Caches of the numeric layer: numeric models in memory, compiled libraries on disk.

Deriving a model's CasADi functions takes from milliseconds (2 DOF) to a fraction of a second
(7 links), compiling their C a second or more; neither is repeated for the same content.

* In memory: :func:`memoized` keeps objects by a key (the numeric layer uses the model's
  ``fingerprint`` and its options) for the life of the process.
* On disk: :func:`compiled_library` compiles C sources into a shared library stored under
  ``cache_dir() / <sha256 of sources + compiler + flags>``, so the same content is compiled
  once per machine. :func:`compile_in_background` starts the same build in a separate
  process and returns at once (a :class:`BuildJob`): the caller keeps working (the simulation
  horizon evaluates on CasADi's virtual machine meanwhile) and the library lands in the cache
  even if the calling process ends first.

The disk cache lives in ``$ELGAIN_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/elgain_opt``
(``~/.cache/elgain_opt`` by default). :func:`clear_cache` empties both; ``elgain cache --clear``
does the same from the shell.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from ..errors import ValidationError

__all__ = [
    "BuildJob",
    "CompilerError",
    "cache_dir",
    "cache_info",
    "clear_cache",
    "compile_in_background",
    "compiled_library",
    "file_lock",
    "find_compiler",
    "memoized",
    "source_digest",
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


@contextlib.contextmanager
def file_lock(path: Path) -> Iterator[None]:
    """Hold an exclusive ``flock`` on ``path`` (created if need be) for the block's duration.

    For work whose result is written to a shared cache -- a compiled library, a certificate --
    so that a second process or thread asking for the same result at once waits for the
    first's and reads it instead of repeating the work (the test suite's workers, parallel
    designs). The operating system releases the lock if its holder dies. Where no lock can be
    taken (no ``fcntl``, as on Windows; a read-only directory; a file system without
    ``flock``) nothing is held and the block runs as without the lock: the caller must still
    be correct when two of them run at once (publish atomically).
    """
    try:
        import fcntl
    except ImportError:
        yield
        return
    handle = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handle = open(path, "a")  # closed below, which releases the lock
        fcntl.flock(handle, fcntl.LOCK_EX)
    except OSError:
        if handle is not None:
            handle.close()
        handle = None
    try:
        yield
    finally:
        if handle is not None:
            handle.close()


@functools.lru_cache(maxsize=1)
def source_digest() -> str:
    """SHA-256 of the package's own sources (every ``.py`` under ``elgain_opt/``, by path and
    content): the part of a disk-cache key that makes a code change a miss. Once per process
    (reading ~130 files takes a few tens of milliseconds; the compiled-horizon records and the
    certificate cache share it)."""
    h = hashlib.sha256()
    root = Path(__file__).resolve().parents[1]
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def find_compiler() -> str | None:
    """Path of the C compiler (``$CC`` if set, else gcc, cc or clang), or None."""
    return _find_compiler(os.environ.get("CC", "").strip(), os.environ.get("PATH", ""))


@functools.lru_cache(maxsize=8)
def _find_compiler(cc: str, path: str) -> str | None:
    # once per ($CC, $PATH): a search of PATH is a dozen stat calls, and every compiled
    # simulation asks
    for name in [cc] if cc else ["gcc", "cc", "clang"]:
        found = shutil.which(name, path=path or None)
        if found:
            return found
    return None


@functools.lru_cache(maxsize=8)
def _compiler_identity(cc: str) -> str:
    # one ``cc --version`` per process (a few milliseconds each), not one per library looked up
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30)
        return out.stdout.splitlines()[0] if out.stdout else cc
    except (OSError, subprocess.SubprocessError):
        return cc


@dataclass(frozen=True)
class _Build:
    """What one library build needs: where it goes and how it is made."""

    cc: str
    key: str
    final: Path
    lib: Path
    flags: tuple[str, ...]
    c_files: tuple[str, ...]

    def command(self, work: Path) -> list[str]:
        return [self.cc, *self.flags, "-shared", "-fPIC", "-o", str(work / self.lib.name),
                *self.c_files, "-lm"]


def _build_spec(sources: Mapping[str, str], name: str, flags: Sequence[str],
                compiler: str | None, compile: Sequence[str] | None) -> _Build:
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
    final = cache_dir() / key
    return _Build(cc=cc, key=key, final=final, lib=final / f"lib{name}.so", flags=tuple(flags),
                  c_files=tuple(c_files))


def _workdir(build: _Build, sources: Mapping[str, str]) -> Path:
    root = build.final.parent
    try:
        root.mkdir(parents=True, exist_ok=True)
        work = Path(tempfile.mkdtemp(prefix=f".{build.key}-", dir=root))
        for fname, text in sources.items():
            (work / fname).write_text(text)
    except OSError as exc:
        raise ValidationError("ELGAIN_CACHE_DIR", "a writable cache directory", str(root),
                              hint=str(exc)) from exc
    return work


def _publish(work: Path, build: _Build) -> None:
    try:
        work.rename(build.final)  # atomic publish; a concurrent winner is as good as ours
    except OSError:
        if not build.lib.exists():
            raise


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
        The shared library inside :func:`cache_dir`. If a background build of the same
        library (:func:`compile_in_background`) runs in this process, it is waited for.

    Raises
    ------
    ValidationError
        If no C compiler is available or the cache directory cannot be written.
    CompilerError
        If the compiler rejects the sources.
    """
    build = _build_spec(sources, name, flags, compiler, compile)
    if build.lib.exists():
        return build.lib
    job = _JOBS.get(build.key)
    if job is not None:
        job.wait()
        if build.lib.exists():
            return build.lib
    # another process (or thread) building the same library holds this lock: wait for it
    # and take its library, instead of compiling it a second time beside it
    with file_lock(build.final.with_name(f".{build.key}.lock")):
        if build.lib.exists():
            return build.lib
        work = _workdir(build, sources)
        try:
            cmd = build.command(work)
            proc = subprocess.run(cmd, cwd=work, capture_output=True, text=True, timeout=600)
            if proc.returncode != 0:
                raise CompilerError(f"{' '.join(cmd)} failed:\n{proc.stderr.strip()}")
            _publish(work, build)
        finally:
            if work.exists():
                shutil.rmtree(work, ignore_errors=True)
    return build.lib


#: The background builder: compile in the work directory, publish it by one rename, clean up.
#: Plain standard library, so the process starts in milliseconds and imports nothing of ours.
_WORKER = """
import json, os, shutil, subprocess, sys
job = json.loads(sys.argv[1])
lock = None
try:
    try:  # the lock compiled_library takes (file_lock): one build of a library at a time
        import fcntl
        lock = open(job["lock"], "a")
        fcntl.flock(lock, fcntl.LOCK_EX)
    except (ImportError, OSError):
        pass
    ok = os.path.exists(job["lib"]) or subprocess.run(
        job["cmd"], cwd=job["work"], stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL).returncode == 0
    if ok and not os.path.exists(job["lib"]):
        try:
            os.rename(job["work"], job["final"])
        except OSError:
            ok = os.path.exists(job["lib"])
finally:
    shutil.rmtree(job["work"], ignore_errors=True)
    if lock is not None:
        lock.close()
sys.exit(0 if ok else 1)
"""

_JOBS: dict[str, BuildJob] = {}


class BuildJob:
    """A library being compiled by a separate process (:func:`compile_in_background`).

    Attributes
    ----------
    library : pathlib.Path
        Where the library appears once built.
    """

    def __init__(self, library: Path, process: subprocess.Popen):
        self.library = library
        self._process = process

    def done(self) -> bool:
        """True once the library exists or the build has ended (without it: it failed)."""
        return self.library.exists() or self._process.poll() is not None

    def wait(self, timeout: float | None = 600) -> Path | None:
        """Wait for the build; the library, or None if the build failed."""
        if not self.library.exists():
            try:
                self._process.wait(timeout)
            except subprocess.TimeoutExpired:
                return None
        return self.library if self.library.exists() else None


def compile_in_background(sources: Mapping[str, str], *, name: str,
                          flags: Sequence[str] = ("-std=c99", "-O2"),
                          compiler: str | None = None) -> Path | BuildJob:
    """The cached library (a :class:`~pathlib.Path`) if it exists, else a :class:`BuildJob`
    that builds it in a separate process, exactly as :func:`compiled_library` would.

    The process is started in its own session and outlives this one if need be (the library
    is then there for the next run); a build that fails leaves nothing behind, and a later
    :func:`compiled_library` of the same sources reports the compiler's message. One build per
    library runs at a time in a process.

    Raises
    ------
    ValidationError
        If no C compiler is available or the cache directory cannot be written.
    """
    build = _build_spec(sources, name, flags, compiler, None)
    if build.lib.exists():
        return build.lib
    with _LOCK:
        job = _JOBS.get(build.key)
        if job is not None and not job.done():
            return job
        work = _workdir(build, sources)
        args = json.dumps({"cmd": build.command(work), "work": str(work),
                           "final": str(build.final), "lib": str(build.lib),
                           "lock": str(build.final.with_name(f".{build.key}.lock"))})
        proc = subprocess.Popen([sys.executable, "-c", _WORKER, args], cwd=work,
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, start_new_session=True)
        job = _JOBS[build.key] = BuildJob(build.lib, proc)
    return job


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
            if entry.is_dir():  # the entries cache_info counts; lock files go uncounted
                shutil.rmtree(entry, ignore_errors=True)
                removed_disk += 1
            else:
                entry.unlink(missing_ok=True)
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
