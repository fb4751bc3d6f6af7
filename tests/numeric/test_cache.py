"""Caches of the numeric layer (elgain_opt.numeric.cache) and ``elgain cache``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from elgain_opt.cli import main
from elgain_opt.errors import ValidationError
from elgain_opt.numeric import cache

needs_cc = pytest.mark.skipif(cache.find_compiler() is None, reason="needs a C compiler")

SOURCE = {"lib.c": "double twice(double x) { return 2.0 * x; }\n"}


@pytest.fixture(autouse=True)
def _tmp_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("ELGAIN_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


def test_cache_dir_from_env_and_xdg(monkeypatch, tmp_path):
    assert cache.cache_dir() == tmp_path / "cache"
    monkeypatch.delenv("ELGAIN_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache.cache_dir() == tmp_path / "xdg" / "elgain_opt"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert cache.cache_dir() == Path.home() / ".cache" / "elgain_opt"


def test_memoized_builds_once():
    calls = []
    key = ("test_memoized_builds_once",)
    cache.clear_cache(disk=False)
    first = cache.memoized(key, lambda: calls.append(1) or object())
    assert cache.memoized(key, lambda: calls.append(1) or object()) is first
    assert len(calls) == 1
    assert cache.clear_cache(disk=False)["memory_entries"] >= 1
    assert cache.memoized(key, object) is not first


@needs_cc
def test_compiled_library_is_keyed_by_content(_tmp_cache):
    import ctypes

    lib = cache.compiled_library(SOURCE, name="twice")
    assert lib.is_file() and lib.parent.parent == _tmp_cache
    stamp = lib.stat().st_mtime_ns
    assert cache.compiled_library(SOURCE, name="twice") == lib  # not recompiled
    assert lib.stat().st_mtime_ns == stamp
    f = ctypes.CDLL(str(lib)).twice
    f.restype, f.argtypes = ctypes.c_double, [ctypes.c_double]
    assert f(2.5) == 5.0
    other = cache.compiled_library({"lib.c": SOURCE["lib.c"] + "\n"}, name="twice")
    assert other != lib
    info = cache.cache_info()
    assert info["disk_entries"] == 2 and info["disk_bytes"] > 0
    removed = cache.clear_cache()
    assert removed["disk_entries"] == 2 and not lib.exists()


@needs_cc
def test_compiled_library_compiles_only_the_named_files():
    import ctypes

    sources = {"api.c": '#include "impl.c"\ndouble thrice(double x) { return 3 * impl(x); }\n',
               "impl.c": "static double impl(double x) { return x; }\n"}
    lib = cache.compiled_library(sources, name="thrice", compile=["api.c"])
    f = ctypes.CDLL(str(lib)).thrice
    f.restype, f.argtypes = ctypes.c_double, [ctypes.c_double]
    assert f(2.0) == 6.0
    with pytest.raises(ValidationError, match=r"^compile: expected names of files among"):
        cache.compiled_library(sources, name="thrice", compile=["missing.c"])


@needs_cc
def test_compiler_error_is_reported():
    with pytest.raises(cache.CompilerError, match="failed"):
        cache.compiled_library({"bad.c": "int f( {"}, name="bad")


def test_no_compiler_is_a_clear_error(monkeypatch):
    monkeypatch.setenv("CC", "/nonexistent/cc-elgain")
    assert cache.find_compiler() is None
    with pytest.raises(ValidationError, match=r"^compiler: expected a C compiler"):
        cache.compiled_library(SOURCE, name="twice")


def test_unwritable_cache_dir(monkeypatch, tmp_path):
    if cache.find_compiler() is None:
        pytest.skip("needs a C compiler")
    blocker = tmp_path / "blocker"
    blocker.write_text("")
    monkeypatch.setenv("ELGAIN_CACHE_DIR", str(blocker / "sub"))
    with pytest.raises(ValidationError, match=r"^ELGAIN_CACHE_DIR: expected a writable"):
        cache.compiled_library(SOURCE, name="twice")


@needs_cc
def test_cli_cache_info_and_clear(capsys, _tmp_cache):
    cache.compiled_library(SOURCE, name="twice")
    assert main(["cache", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["disk_entries"] == 1 and info["directory"] == str(_tmp_cache)
    assert main(["cache", "--clear", "--json"]) == 0
    cleared = json.loads(capsys.readouterr().out)
    assert cleared["cleared"] is True and cleared["disk_entries"] == 1
    assert cache.cache_info()["disk_entries"] == 0


@needs_cc
def test_compile_in_background_builds_the_same_library(_tmp_cache):
    job = cache.compile_in_background(SOURCE, name="twice")
    assert isinstance(job, cache.BuildJob)
    # a blocking request for the same library waits for that build instead of a second one
    lib = cache.compiled_library(SOURCE, name="twice")
    assert job.wait() == lib and job.done()
    assert cache.compile_in_background(SOURCE, name="twice") == lib  # cached: the path
    # the library's directory, and the lock its builds took (a file)
    assert [e.name for e in _tmp_cache.iterdir() if e.is_dir()] == [lib.parent.name]


@needs_cc
def test_a_failed_background_build_leaves_nothing_and_reports_later(_tmp_cache):
    bad = {"lib.c": "double twice(double x) { return 2.0 * ; }\n"}
    job = cache.compile_in_background(bad, name="bad")
    assert job.wait() is None and job.done()
    assert not _tmp_cache.exists() or all(e.name.endswith(".lock") for e in _tmp_cache.iterdir())
    with pytest.raises(cache.CompilerError, match="error"):
        cache.compiled_library(bad, name="bad")


@needs_cc
def test_two_builds_of_one_library_at_once_compile_it_once(_tmp_cache, tmp_path):
    """Two threads (as two processes would) asking for the same new library at once: the
    second waits on the first's lock and takes its library; the compiler runs once."""
    import shutil
    import threading

    pytest.importorskip("fcntl")  # without flock there is no lock, by design

    log = tmp_path / "calls"
    cc = tmp_path / "cc-counting"
    real = shutil.which(cache.find_compiler())
    # a compiler that logs each compile (not its --version, which names it in the key) and
    # takes a second over it, so that the two requests overlap
    cc.write_text(f'#!/bin/sh\ncase "$1" in --version) exec {real} "$@";; esac\n'
                  f'echo compile >> "{log}"\nsleep 1\nexec {real} "$@"\n')
    cc.chmod(0o755)
    out = []
    threads = [threading.Thread(target=lambda: out.append(
        cache.compiled_library(SOURCE, name="twice", compiler=str(cc)))) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(out) == 2 and out[0] == out[1] and out[0].is_file()
    assert log.read_text().splitlines() == ["compile"]
