"""PIDGains: validation at construction, the parallel form, round trips."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from elgain_opt import PIDGains, ValidationError
from elgain_opt.gains import as_gains


def test_vectors_and_derived_quantities():
    g = PIDGains([15, 20], [15, 30], alpha0=2, alpha1=32)
    assert g.n == 2
    assert g.alpha == 34.0
    assert g.kp.tolist() == [15.0, 20.0]
    assert g.ki.tolist() == [15.0, 30.0]
    pid = g.standard_pid()
    assert pid.p.tolist() == [34 * 15, 34 * 20]
    assert pid.i.tolist() == [34 * 15, 34 * 30]
    assert pid.d.tolist() == [34.0, 34.0]


def test_diagonal_matrices_and_scalars_are_accepted():
    g = PIDGains(np.diag([15.0, 20.0]), np.diag([15.0, 30.0]), 2, 32)
    assert g == PIDGains([15, 20], [15, 30], 2, 32)
    # a scalar is broadcast to the other gain's length
    assert PIDGains(15, [15, 30], 2, 32).kp.tolist() == [15.0, 15.0]
    assert PIDGains(15, 15, 2, 32).n == 1


def test_arrays_are_read_only_and_copied():
    kp = np.array([15.0, 15.0])
    g = PIDGains(kp, [15, 15], 2, 32)
    kp[0] = -1.0  # the caller's array is not shared
    assert g.kp[0] == 15.0
    with pytest.raises(ValueError):
        g.kp[0] = 3.0
    with pytest.raises(AttributeError):
        g.alpha0 = 3.0  # frozen


def test_round_trip_and_hash():
    g = PIDGains([15, 20], [15, 30], 2, 32)
    d = g.to_dict()
    assert d == {"kp": [15.0, 20.0], "ki": [15.0, 30.0], "alpha0": 2.0, "alpha1": 32.0,
                 "alpha": 34.0}
    g2 = PIDGains.from_dict(d)
    assert g2 == g and hash(g2) == hash(g)
    assert PIDGains.from_dict({k: d[k] for k in ("kp", "ki", "alpha0", "alpha1")}) == g
    assert g != PIDGains([15, 20], [15, 30], 2, 33)


BAD = [
    (dict(kp=[15, -1], ki=[15, 15]), r"kp\[1\]: expected a positive number"),
    (dict(kp=[15, 0], ki=[15, 15]), r"kp\[1\]: expected a positive number"),
    (dict(kp=[15, 15], ki=[float("nan"), 15]), r"ki\[0\]: expected a finite positive number"),
    (dict(kp=[math.inf, 15], ki=[15, 15]), r"kp\[0\]: expected a finite positive number"),
    (dict(kp=[[15, 1], [0, 15]], ki=[15, 15]),
     r"kp: expected a diagonal matrix .*off-diagonal entry 1\.0 at \[0, 1\]"),
    (dict(kp=[[15, 0, 0], [0, 15, 0]], ki=[15, 15]),
     r"kp: expected a vector or a square diagonal matrix, received a 2x3 matrix"),
    (dict(kp=[15, 15, 15], ki=[15, 15]), r"ki: expected 3 entries, one per joint like kp, "
                                        r"received 2 entries"),
    (dict(kp=[15, 2], ki=[15, 2]),
     r"kp\[1\], ki\[1\]: expected K_P\^2 > 2 K_I at joint 2 \(condition of \(4\.2\)\), "
     r"received kp\^2 = 4 <= 2 ki = 4"),
    (dict(kp=[1, 15], ki=[3, 15]), r"K_P\^2 > 2 K_I at joint 1 .*raise kp\[0\] above 2\.449"),
    (dict(kp="abc", ki=[15]), r"kp: expected a vector of numbers or a diagonal matrix"),
    (dict(kp=[], ki=[15]), r"kp: expected at least one joint, received an empty list"),
    (dict(alpha0=0.0), r"alpha0: expected a positive number, received 0\.0"),
    (dict(alpha0=-2.0), r"alpha0: expected a positive number"),
    (dict(alpha1=float("nan")), r"alpha1: expected a finite positive number"),
    (dict(alpha1="x"), r"alpha1: expected a positive number, received x"),
]


@pytest.mark.parametrize(("kwargs", "message"), BAD)
def test_bad_inputs_name_the_field(kwargs, message):
    args = {"kp": [15, 15], "ki": [15, 15], "alpha0": 2.0, "alpha1": 32.0, **kwargs}
    with pytest.raises(ValidationError, match=message):
        PIDGains(**args)


def test_several_problems_are_reported_together():
    with pytest.raises(ValidationError) as info:
        PIDGains([-1, 15], [15, 15], alpha0=0, alpha1=1)
    text = str(info.value)
    assert "kp[0]" in text and "alpha0" in text


@pytest.mark.parametrize(("data", "message"), [
    ({"kp": [15], "ki": [15], "alpha0": 2}, r"gains: expected keys .* missing alpha1"),
    ({"kp": [15], "ki": [15], "alpha0": 2, "alpha1": 3, "kd": 1}, r"unknown kd"),
    ({"kp": [15], "ki": [15], "alpha0": 2, "alpha1": 3, "alpha": 6}, r"alpha: expected alpha0"),
    ([1, 2], r"gains: expected a mapping"),
])
def test_from_dict_bad_inputs(data, message):
    with pytest.raises(ValidationError, match=message):
        PIDGains.from_dict(data)


@settings(max_examples=60, deadline=None)
@given(st.floats(0.01, 1e4, allow_nan=False), st.integers(-3, 3))
def test_condition_4_2_is_decided_exactly(ki, ulps):
    """At the boundary kp = sqrt(2 ki) the verdict is the exact-arithmetic one, not a float's."""
    kp = math.sqrt(2 * ki)
    for _ in range(abs(ulps)):
        kp = math.nextafter(kp, math.inf if ulps > 0 else 0.0)
    holds = Fraction(kp) ** 2 > 2 * Fraction(ki)
    if holds:
        assert PIDGains([kp], [ki], 1, 1).kp[0] == kp
    else:
        with pytest.raises(ValidationError, match=r"K_P\^2 > 2 K_I at joint 1"):
            PIDGains([kp], [ki], 1, 1)


# ---- as_gains: the one gains parser ---------------------------------------------------------
G = PIDGains([15, 20], [15, 10], alpha0=2, alpha1=32)


def _document(g: PIDGains) -> dict:
    """A gains file's document as elgain_opt.outputs.export writes it (paper + standard form)."""
    std = g.standard_pid()
    return {"joints": {f"q{i + 1}": {"p": std.p[i], "i": std.i[i], "d": std.d[i]}
                       for i in range(g.n)},
            "paper_form": g.to_dict(), "period_s": 1e-3}


@pytest.mark.parametrize("form", [
    G,
    G.to_dict(),
    {"kp": [15, 20], "ki": [15, 10], "alpha0": 2, "alpha1": 32},
    {"gains": G.to_dict(), "lambda_min_T": 1.0, "exact_verified": True},  # a certificate's
    {**G.to_dict(), "objective": "paper", "certificate": {}, "standard_pid": {}},  # design.json
    _document(G),
    "15,20,15,10,2,32",
    " 15, 20, 15, 10, 2, 32 ",
    "15,20,15,10,sqrt(4),32",
    ([15, 20], [15, 10], 2, 32),
], ids=["PIDGains", "to_dict", "mapping", "certificate", "design.json", "gains-file-doc",
        "per-joint-text", "spaces", "expression", "sequence"])
def test_every_form_reads_to_the_same_gains(form):
    assert as_gains(form) == G
    assert as_gains(form, n=2) == G


def test_objects_holding_gains_and_broadcasting():
    class Holder:
        gains = G

    assert as_gains(Holder()) is G
    assert as_gains("15,15,2,32", n=3).kp.tolist() == [15.0] * 3
    assert as_gains({"kp": 15, "ki": 15, "alpha0": 2, "alpha1": 32}, n=2).n == 2
    assert as_gains("15,15,2,32").n == 1  # without n, four numbers are one joint


@pytest.mark.parametrize("suffix", [".json", ".yaml", ".yml"])
def test_files(tmp_path, suffix):
    import json

    import yaml

    path = tmp_path / f"g{suffix}"
    doc = json.loads(json.dumps(_document(G), default=float))
    path.write_text(json.dumps(doc) if suffix == ".json" else yaml.safe_dump(doc))
    assert as_gains(path) == G and as_gains(str(path), n=2) == G


@pytest.mark.parametrize(("value", "message"), [
    ("15,15,2,-32", r"^alpha1: expected a positive number, received -32\.0"),
    ("15,15,2", r"^gains: expected 4 or 6 comma-separated numbers: KP,KI,ALPHA0,ALPHA1 "
                r"\(every joint\) or kp1,kp2,ki1,ki2,ALPHA0,ALPHA1 \(per joint\), received 3"),
    ("1,2,3,4,5,6,7,8", r"^gains: expected 4 or 6 comma-separated numbers"),
    ("15,x,2,32", r"^ki: expected a number, received x"),
    ("15,-1,15,15,2,32", r"^kp\[1\]: expected a positive number"),
    ("1,15,15,15,2,32", r"^kp\[0\], ki\[0\]: expected K_P\^2 > 2 K_I at joint 1"),
    ((15, 15, 34), r"^gains: expected \(kp, ki, alpha0, alpha1\), received a sequence of 3"),
    ({"kp": 15, "ki": 15, "alpha": 34}, r"^gains: expected keys kp, ki, alpha0, alpha1, "
                                        r"received missing alpha0, alpha1 \(alpha alone"),
    ({"kp": 15, "ki": 15, "alpha0": 2, "alpha1": 3, "kd": 1}, r"unknown kd"),
    ({"kp": 15, "ki": 15, "alpha0": 2, "alpha1": 3, "alpha": 6}, r"^alpha: expected alpha0"),
    ({"gains": {"kp": [15, -1], "ki": 15, "alpha0": 2, "alpha1": 3}},
     r"^gains\.kp\[1\]: expected a positive number"),
    ({"joints": {}}, r"^paper_form: expected the paper form"),
    ({"paper_form": {"kp": [1], "ki": [1], "alpha0": 1, "alpha1": 1}, "joints": {"q1": {}}},
     r"^paper_form\.kp\[0\], paper_form\.ki\[0\]: expected K_P\^2 > 2 K_I"),
    ({"paper_form": G.to_dict(), "joints": {"q1": {"p": 1, "i": 1, "d": 1}}},
     r"^joints: expected 2 joints like paper_form"),
    ({**_document(G), "joints": {"a": {"p": 510, "i": 510, "d": 34}, "b": {"p": 1}}},
     r"^joints\.b\.p: expected 680\.0 \(= the paper form's\), received 1"),
    (G, None),
    (object(), r"^gains: expected PIDGains, a mapping"),
])
def test_bad_gains_name_the_field(value, message):
    if message is None:  # the right gains, the wrong robot
        with pytest.raises(ValidationError, match=r"^gains: expected gains for 3 joints"):
            as_gains(value, n=3)
        return
    with pytest.raises(ValidationError, match=message):
        as_gains(value, n=2 if isinstance(value, str) else None)


@pytest.mark.parametrize(("content", "message"), [
    ("{not json", r"^gains: expected a JSON or YAML gains file, received .*g\.json"),
    ("[1, 2]", r"expected a file holding a mapping"),
    ('{"kp": [15], "ki": [15], "alpha0": 2, "alpha1": -1}',
     r"^.*g\.json: alpha1: expected a positive number"),
])
def test_bad_files(tmp_path, content, message):
    p = tmp_path / "g.json"
    p.write_text(content)
    with pytest.raises(ValidationError, match=message):
        as_gains(p)
    with pytest.raises(ValidationError, match=r"^gains: expected a readable gains file"):
        as_gains(tmp_path / "missing.yaml")


_value = st.one_of(st.floats(-50, 50, allow_nan=False), st.sampled_from([0.0, math.nan, 1e-300]))


@given(_value, _value, _value, _value)
def test_one_validation_for_every_form(kp, ki, a0, a1):
    """Text, mapping, sequence and PIDGains accept and refuse the same gains, naming the same
    fields: codegen refuses what certify refuses."""
    def outcome(make):
        try:
            return make().to_dict()
        except ValidationError as exc:
            return sorted(p.field for p in getattr(exc, "problems", [exc]))

    direct = outcome(lambda: PIDGains([kp], [ki], a0, a1))
    assert outcome(lambda: as_gains(f"{kp!r},{ki!r},{a0!r},{a1!r}", n=1)) == direct
    assert outcome(lambda: as_gains({"kp": [kp], "ki": [ki], "alpha0": a0, "alpha1": a1})) == direct
    assert outcome(lambda: as_gains(([kp], [ki], a0, a1))) == direct
