"""A disk cache of certificates and of the deterministic work around them, keyed by every input.

The closed-loop certificate (:func:`elgain_opt.certify.closed_loop.closed_loop_certificate`) of
the paper's design takes seconds to tens of seconds: sound interval bounds of the reference
(:func:`elgain_opt.certify.reference.reference_bounds`) and a fixed point of SDP solves each
re-proved in rational arithmetic. Both are deterministic functions of their inputs, so a
second ``elgain design`` of the same specification need not redo them. This module keeps

* certificates: ``cache_dir() / "certificates" / <key>.json``, the result's JSON
  (:meth:`ClosedLoopResult.to_dict`) rebuilt into a :class:`ClosedLoopResult`; a ``proved``
  or ``disproved`` result only if its exact rational re-check passed when it was made
  (``exact_verified``), a ``not_proved`` one always (it claims nothing; keeping it spares a
  second design the same failed SDPs);
* reference bounds: ``cache_dir() / "reference_bounds" / <key>.json``
  (:meth:`ReferenceBounds.to_dict`);
* SDP solver outputs: ``cache_dir() / "sdp" / <key>.json`` -- the margins of Theorems 1-2 and
  the peak-bound search, keyed by the exact bytes of their coefficient matrices. They are
  candidates only: every reported value is re-proved exactly from them on a hit as on a miss,
  so a record spares cvxpy's import and the solve, never a proof. Only optimal margins are
  recorded (a failed one is solved again); every outcome of the peak search is (a failed solve
  contributes no candidate);
* deterministic numbers of the design stage: ``cache_dir() / "numbers" / <key>.json`` (the
  torque model's root searches, the disturbance bound, the validation runs' peaks), keyed by
  exactly their inputs.

The key is the SHA-256 of every input: the gains exactly (``float.hex``), the model's content
(its fingerprint, its inertia floor and ceiling, joint kinds, name), the reference (the
SymPy ``srepr`` of the exact pieces the certificate reads, the bounds themselves, or -- for
the paper's reference, whose pieces are a function of the package's code -- its name), the
disturbance bound, the controller period, the noise bound, the horizon -- and the version of
the code that made the record (:func:`code_version`): the package's own sources and the
installed SymPy, NumPy, mpmath, cvxpy, Clarabel and SciPy. Any change of these is a miss, and
a miss recomputes.

A record that cannot be read, does not parse, names another key or does not rebuild is
ignored (recomputed and overwritten), never an error; a record that cannot be written only
costs the next process the computation. ``ELGAIN_CERT_CACHE=0`` bypasses the cache (nothing
read, nothing written); ``elgain cache --clear`` (:func:`elgain_opt.numeric.cache.clear_cache`)
empties it with the compiled code.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # loaded where used: the design's torque model imports this module
    from ..gains import PIDGains
    from ..model.euler_lagrange import EulerLagrangeModel
    from .closed_loop import ClosedLoopResult
    from .reference import NoiseBound, ReferenceBounds
    from .regulation import RegulationTest, RegulationWitness

__all__ = ["array_key", "cache_enabled", "cached_closed_loop", "cached_margin", "cached_number",
           "cached_peak_solve", "cached_reference_bounds", "cached_vector", "code_version",
           "library_identity", "record_path"]

#: The record format; a change of it (or of anything in :func:`code_version`) is a miss.
FORMAT = 1
_ENV = "ELGAIN_CERT_CACHE"
_LIBRARIES = ("sympy", "numpy", "mpmath", ("cvxpy", "cvxpy-base"), "clarabel", "scipy")


def cache_enabled() -> bool:
    """False when ``$ELGAIN_CERT_CACHE`` is ``0``, ``no``, ``off`` or ``false``."""
    return os.environ.get(_ENV, "").strip().lower() not in {"0", "no", "off", "false"}


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """SHA-256 of the package's sources and of the installed libraries a certificate depends
    on: a record made by other code is never read. Once per process (a few ms).

    A library is identified by its ``*.dist-info`` name (name and version) and the size and
    modification time of its ``__init__`` (``importlib.metadata.version`` costs ~10 ms per
    library, more than everything else here; this needs one directory listing)."""
    h = hashlib.sha256(f"format {FORMAT}".encode())
    for lib in _LIBRARIES:
        h.update(f"{lib}={library_identity(lib)}\0".encode())
    from ..numeric.cache import source_digest

    h.update(source_digest().encode())
    return h.hexdigest()


@functools.lru_cache(maxsize=16)
def library_identity(lib: str | tuple[str, ...]) -> str:
    """An installed library's identity without importing it: its ``__init__``'s path, size
    and modification time and its ``*.dist-info`` name(s) (name and version); ``lib`` is the
    import name, or (import name, distribution names...)."""
    import importlib.util

    names = (lib,) if isinstance(lib, str) else lib
    try:
        spec = importlib.util.find_spec(names[0])
        origin = spec.origin if spec is not None else None
        if not origin:
            return "absent"
        st = os.stat(origin)
        site = Path(origin).resolve().parents[1]
        prefixes = tuple(n.replace("-", "_") + "-" for n in names)
        dists = sorted(d for d in os.listdir(site)
                       if d.endswith(".dist-info") and d.startswith(prefixes))
        return f"{origin}:{st.st_size}:{st.st_mtime_ns}:{','.join(dists)}"
    except (ImportError, OSError, ValueError):
        return "absent"


# ---- keys ---------------------------------------------------------------------------------------

def _num(x: Any) -> Any:
    """An exact, hashable spelling of a number (None stays None)."""
    if x is None:
        return None
    return float(x).hex()


def _model_key(model: EulerLagrangeModel) -> list[Any]:
    """Everything of the model the certificate reads: its terms and ranges (fingerprint) and
    the structural facts the fingerprint leaves out."""
    import sympy as sp

    floor = None if model.inertia_floor is None else sp.srepr(model.inertia_floor)
    return [model.fingerprint, model.name, floor, _num(model.inertia_ceiling),
            None if model.joint_kinds is None else list(model.joint_kinds)]


def _reference_key(reference: Any, horizon: float | None) -> Any:
    """What the certificate reads of a reference: the exact pieces of q_d on the horizon
    (``sympy_pieces(horizon)``), the bounds themselves, or the regulation class."""
    import sympy as sp

    from .reference import ReferenceBounds

    if reference is None or isinstance(reference, str):
        return ["name", reference]
    if isinstance(reference, ReferenceBounds):
        return ["bounds", json.dumps(reference.to_dict(), sort_keys=True)]
    pieces = getattr(reference, "sympy_pieces", None)
    if pieces is None:
        return None  # not a reference the certificate reads: no key, no cache
    return ["pieces", sp.srepr(pieces(horizon))]


def _digest(kind: str, parts: list[Any]) -> str:
    body = json.dumps([kind, code_version(), parts], sort_keys=True)
    return hashlib.sha256(body.encode()).hexdigest()


def record_path(kind: str, key: str) -> Path:
    """Where the record of ``key`` lives (``kind``: ``certificates`` or ``reference_bounds``)."""
    from ..numeric.cache import cache_dir

    return cache_dir() / kind / f"{key[:40]}.json"


def _read(kind: str, key: str) -> dict[str, Any] | None:
    try:
        record = json.loads(record_path(kind, key).read_text())
        if record.get("key") != key or record.get("format") != FORMAT:
            return None
        return record["value"]
    except Exception:  # missing, unreadable or corrupted: a miss
        return None


def _write(kind: str, key: str, value: dict[str, Any]) -> None:
    path = record_path(kind, key)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps({"format": FORMAT, "key": key, "value": value}))
        tmp.replace(path)  # atomic: a reader sees the old record or the new one
    except (OSError, TypeError, ValueError):
        pass


def _computing(kind: str, key: str) -> contextlib.AbstractContextManager[None]:
    """An exclusive lock on ``key``'s record while it is computed
    (:func:`elgain_opt.numeric.cache.file_lock` on ``<record>.lock``), so that a second
    process or thread asking for the same record at once waits for the first's and reads it
    instead of repeating minutes of SDPs.

    Locks nest in one order only -- a certificate's computation may take its reference's
    bounds' lock, never the reverse -- so two holders cannot wait on each other."""
    from ..numeric.cache import file_lock

    return file_lock(record_path(kind, key).with_suffix(".lock"))


def _once(kind: str, key: str, load: Callable[[dict[str, Any] | None], Any],
          compute: Callable[[], Any], record: Callable[[Any], dict[str, Any] | None]) -> Any:
    """The result rebuilt from ``key``'s record (``load`` gives None for a missing or unusable
    one), else ``compute()`` under the record's lock -- reading it again once the lock is
    held, since another process may have written it meanwhile -- recorded as ``record``
    (None: not kept)."""
    found = load(_read(kind, key))
    if found is not None:
        return found
    with _computing(kind, key):
        found = load(_read(kind, key))  # made by another process while this one waited
        if found is not None:
            return found
        result = compute()
        value = record(result)
        if value is not None:
            _write(kind, key, value)
    return result


# ---- rebuilding ---------------------------------------------------------------------------------

def _tuple(v: Any) -> tuple:
    return tuple(float(x) for x in v)


def _witness(d: dict[str, Any] | None) -> RegulationWitness | None:
    from .regulation import RegulationWitness

    if d is None:
        return None
    re_, im = d["eigenvalue"]
    return RegulationWitness(_tuple(d["q"]), complex(re_, im), d["rhp_roots"], bool(d["exact"]),
                             d["how"])


def _regulation(d: dict[str, Any] | None) -> RegulationTest | None:
    from .regulation import RegulationTest

    if d is None:
        return None
    return RegulationTest(bool(d["disproved"]), float(d["max_real"]), _tuple(d["worst_q"]),
                          _witness(d["witness"]), int(d["points"]), d["searched"])


def result_from_dict(d: dict[str, Any], timings: dict[str, float] | None = None
                     ) -> ClosedLoopResult:
    """The :class:`ClosedLoopResult` whose :meth:`~ClosedLoopResult.to_dict` is ``d``."""
    from .closed_loop import ClosedLoopBounds, ClosedLoopResult, Status

    bounds = None
    if d["eps_bound"] is not None:
        bounds = ClosedLoopBounds(_tuple(d["eps_bound"]), _tuple(d["e_bound"]),
                                  _tuple(d["edot_bound"]), _tuple(d["tau_bound"]))
    return ClosedLoopResult(
        Status(d["status"]), d["method"], bounds, d["region"], dict(d["margins"]),
        bool(d["exact_verified"]), failed=d["failed"], failed_by=d["failed_by"],
        witness=_witness(d["witness"]), regulation=_regulation(d["regulation"]),
        assumptions=d["assumptions"], timings=dict(d["timings"] if timings is None else timings))


def bounds_from_dict(d: dict[str, Any]) -> ReferenceBounds:
    """The :class:`ReferenceBounds` whose :meth:`~ReferenceBounds.to_dict` is ``d``."""
    from .reference import ReferenceBounds, ReferenceSlice

    slices = None if d["slices"] is None else tuple(
        ReferenceSlice(float(s["t0"]), float(s["t1"]),
                       tuple((float(lo), float(hi)) for lo, hi in s["box"]),
                       _tuple(s["qd_joint"]), _tuple(s["qdd_joint"])) for s in d["slices"])
    return ReferenceBounds(
        tuple((float(lo), float(hi)) for lo, hi in d["box"]), _tuple(d["qd_joint"]),
        float(d["Q1"]), float(d["Q2"]), float(d["Q3"]), _tuple(d["ID_joint"]), float(d["dID"]),
        _tuple(d["ID0"]), float(d["horizon"]), d["method"],
        None if d["dID_joint"] is None else _tuple(d["dID_joint"]), slices)


def _round_trips(value: dict[str, Any], rebuild: Callable[[dict], Any]) -> dict | None:
    """``value`` as JSON, if it parses back to the same object (else it is not cached)."""
    try:
        text = json.dumps(value)
        back = json.loads(text)
        if json.dumps(rebuild(back).to_dict()) != text:
            return None
        return back
    except (TypeError, ValueError, KeyError):
        return None


# ---- the cached calls ---------------------------------------------------------------------------

def cached_reference_bounds(model: EulerLagrangeModel, reference: Any, horizon: float | None,
                            compute: Callable[[], ReferenceBounds],
                            reference_key: list | None = None) -> ReferenceBounds:
    """``compute()`` (the reference's sound bounds for ``model``), from the disk cache when a
    record of the same model, pieces and horizon made by the same code exists.

    ``reference_key``: the reference's key when its pieces are fixed by the package's code
    (``["code", <function>]``, sound since the sources are in every key); else its pieces'
    ``srepr``."""
    ref_key = reference_key or _reference_key(reference, horizon)
    if not cache_enabled() or ref_key is None or ref_key[0] not in ("pieces", "code"):
        return compute()
    key = _digest("reference_bounds", [_model_key(model), ref_key, _num(horizon)])
    return _once("reference_bounds", key, lambda d: _rebuilt(d, bounds_from_dict), compute,
                 lambda rb: _round_trips(rb.to_dict(), bounds_from_dict))


def _rebuilt(d: dict[str, Any] | None, rebuild: Callable[[dict], Any]) -> Any:
    """``rebuild(d)``, or None for no record or one that does not rebuild (recomputed)."""
    if d is None:
        return None
    try:
        return rebuild(d)
    except Exception:
        return None


def _claims_only_what_it_checked(d: dict[str, Any]) -> bool:
    """Whether a closed-loop outcome may be kept and returned: ``proved`` and ``disproved``
    only with their exact re-check passed; ``not_proved`` always, since it claims nothing (a
    design that tries the same gains again would only re-run the same SDPs to the same
    failure -- the ``bound`` objective's own minimiser costs 15 vertex solves)."""
    status = d.get("status")
    if status == "not_proved":
        return True
    return status in ("proved", "disproved") and d.get("exact_verified") is True


def cached_closed_loop(g: PIDGains, model: EulerLagrangeModel, *, reference: Any,
                       disturbance_bound: float, dt: float | None, noise: NoiseBound | None,
                       horizon: float | None, compute: Callable[[], ClosedLoopResult],
                       reference_key: list | None = None) -> ClosedLoopResult:
    """``compute()`` (the closed-loop certificate of these inputs), from the disk cache when a
    record of the same inputs made by the same code exists: an exactly verified ``proved`` or
    ``disproved``, or a ``not_proved`` (``reference_key`` as for
    :func:`cached_reference_bounds`).

    A hit's ``timings`` are ``{"cache_load": seconds}``; everything else is the record's.
    """
    from .reference import NoiseBound

    if not cache_enabled():
        return compute()
    t0 = time.perf_counter()
    try:
        ref_key = reference_key or _reference_key(reference, horizon)
        D = float(disturbance_bound)
        parts = [
            [g.n, [_num(v) for v in np.asarray(g.kp, float)],
             [_num(v) for v in np.asarray(g.ki, float)], _num(g.alpha0), _num(g.alpha1)],
            _model_key(model), ref_key, _num(D), _num(dt),
            # the certificate reads None as NoiseBound(): one key for both
            json.dumps((noise or NoiseBound()).to_dict(), sort_keys=True), _num(horizon),
        ]
    except Exception:  # inputs the certificate rejects (it names them): nothing to key
        return compute()
    if ref_key is None or not math.isfinite(D):
        return compute()
    key = _digest("closed_loop", parts)

    def load(d: dict[str, Any] | None) -> ClosedLoopResult | None:
        if d is None or not _claims_only_what_it_checked(d):
            return None
        return _rebuilt(d, lambda d: result_from_dict(d, {"cache_load":
                                                          time.perf_counter() - t0}))

    def record(res: ClosedLoopResult) -> dict[str, Any] | None:
        d = res.to_dict()
        return _round_trips(d, result_from_dict) if _claims_only_what_it_checked(d) else None

    return _once("certificates", key, load, compute, record)


# ---- solver outputs -----------------------------------------------------------------------------
# The SDPs of Theorems 1-2 and of the peak bounds (cvxpy + Clarabel, ~0.5 s to import and a few
# tenths of a second to solve) are deterministic functions of their numbers. Their outputs are
# only *candidates*: every value a certificate reports is re-proved exactly from them
# (:func:`elgain_opt.certify.certificate.exact_step`, :func:`elgain_opt.certify.peak._sdp`), on
# a hit as on a miss. A recorded output therefore cannot make a certificate claim more than it
# proves; it only spares cvxpy and the solve.

def _array_key(a: Any) -> list[Any]:
    arr = np.ascontiguousarray(np.asarray(a, dtype=float))
    return [list(arr.shape), hashlib.sha256(arr.tobytes()).hexdigest()]


def _arr(v: Any) -> np.ndarray | None:
    return None if v is None else np.asarray(v, dtype=float)


def cached_margin(name: str, A: list[np.ndarray], B: list[np.ndarray] | None,
                  compute: Callable[[], Any]) -> Any:
    """``compute()`` (:func:`elgain_opt.certify.lmi.max_margin` of these blocks), from the disk
    cache when the same blocks were solved by the same code. A hit's ``solve_time`` is 0 (no
    solve in this run)."""
    if not cache_enabled():
        return compute()
    key = _digest("max_margin", [name, [_array_key(a) for a in A],
                                 None if B is None else [_array_key(b) for b in B]])
    found = _read("sdp", key)
    if found is not None:
        try:
            from .lmi import SDPResult  # no cvxpy: it loads where a problem is solved

            return SDPResult(found["name"], found["value"], found["status"],
                             bool(found["certificate"]),
                             {"t": found["t"], "per_block": found["per_block"]},
                             [np.asarray(z, dtype=float) for z in found["dual"]], 0.0,
                             float(found["tolerance"]))
        except Exception:  # a record that does not rebuild: solve again
            pass
    res = compute()
    if not (res.certificate and res.status == "optimal"):
        return res  # only an output that counts is recorded: a failed solve is tried again
    try:
        value = {"name": res.name, "value": res.value, "status": res.status,
                 "certificate": res.certificate, "t": res.primal.get("t"),
                 "per_block": list(res.primal.get("per_block", [])),
                 "dual": [np.asarray(z, dtype=float).tolist() for z in res.dual],
                 "tolerance": res.tolerance}
        json.dumps(value)
    except (TypeError, ValueError, AttributeError):
        return res
    _write("sdp", key, value)
    return res


def cached_peak_solve(F: np.ndarray, G: np.ndarray, weight: np.ndarray,
                      compute: Callable[[], tuple]) -> tuple:
    """``compute()`` (one :meth:`elgain_opt.certify.lmi.PeakProblem.solve` of these
    coefficients: status, ok, v, g, seconds), from the disk cache when the same coefficients
    were solved by the same code (a hit's seconds are 0)."""
    if not cache_enabled():
        return compute()
    key = _digest("peak_sdp", [_array_key(F), _array_key(G), _array_key(weight)])
    found = _read("sdp", key)
    if found is not None:
        try:
            return (found["status"], bool(found["ok"]), _arr(found["v"]), _arr(found["g"]), 0.0)
        except Exception:
            pass
    # every outcome is recorded, a failed one too: a solve that ends optimal_inaccurate
    # gives no candidate (the search treats it as +inf), and the same numbers end the same
    status, ok, v, g, _dt = out = compute()
    value = {"status": status, "ok": bool(ok),
             "v": None if v is None else np.asarray(v, dtype=float).tolist(),
             "g": None if g is None else np.asarray(g, dtype=float).tolist()}
    _write("sdp", key, value)
    return out


# ---- deterministic numbers of later stages ------------------------------------------------------

_NUMBERS: dict[str, float] = {}


def cached_number(kind: str, arrays: list[Any], numbers: list[float],
                  compute: Callable[[], float], texts: tuple[str, ...] = ()) -> float:
    """``compute()``, a deterministic float of ``arrays`` (by their exact bytes), ``numbers``
    (exactly) and ``texts``, kept in memory and on disk (``cache_dir() / "numbers"``) per code
    version -- for the design's torque-model root searches and the disturbance bound, whose
    inputs repeat from run to run."""
    if not cache_enabled():
        return compute()
    key = _digest(kind, [[_array_key(a) for a in arrays], [_num(x) for x in numbers],
                         list(texts)])
    if key in _NUMBERS:
        return _NUMBERS[key]
    found = _read("numbers", key)
    if isinstance(found, dict) and isinstance(found.get("value"), float):
        _NUMBERS[key] = found["value"]
        return found["value"]
    value = float(compute())
    _NUMBERS[key] = value
    _write("numbers", key, {"value": value})
    return value


def cached_vector(kind: str, parts: list[Any], compute: Callable[[], Any]) -> np.ndarray:
    """``compute()``, a deterministic float vector of ``parts`` (JSON-able; arrays given as
    :func:`array_key`), kept on disk (``cache_dir() / "numbers"``) per code version -- for the
    peaks of the design's validation runs (a compiled function of exactly these inputs)."""
    if not cache_enabled():
        return np.asarray(compute(), dtype=float)
    key = _digest(kind, parts)
    found = _read("numbers", key)
    if isinstance(found, dict) and isinstance(found.get("vector"), list):
        try:
            return np.array(found["vector"], dtype=float).reshape(found["shape"])
        except (TypeError, ValueError):
            pass
    value = np.asarray(compute(), dtype=float)
    _write("numbers", key, {"vector": value.reshape(-1).tolist(), "shape": list(value.shape)})
    return value


def array_key(a: Any) -> list[Any]:
    """A key part for an array: its shape and the SHA-256 of its float64 bytes."""
    return _array_key(a)
