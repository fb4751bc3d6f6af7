"""loop_sdp._clarabel_min_t: the direct Clarabel call of the closed-loop SDPs."""

from __future__ import annotations

import clarabel
import numpy as np
import pytest

from elgain_opt.certify import loop_sdp


def _tiny(**settings):
    """min t s.t. [[t, 1], [1, 1]] >= 0 (t >= 1), as b - A z in Clarabel's PSD triangle."""
    G0 = np.array([[0.0, 1.0], [1.0, 1.0]])
    Gt = np.array([[1.0, 0.0], [0.0, 0.0]])
    rows_b = [loop_sdp._svec(G0)]
    rows_A = [-loop_sdp._svec(Gt)[:, None]]
    return loop_sdp._clarabel_min_t(rows_A, rows_b, [clarabel.PSDTriangleConeT(2)], 1, 0,
                                    **settings)


@pytest.mark.parametrize("method", ["qdldl", "faer"])
def test_each_kkt_solver_finds_the_minimum(method):
    z = _tiny(direct_solve_method=method, max_threads=1)
    assert z[0] == pytest.approx(1.0, abs=1e-6)


def test_a_clarabel_without_faer_falls_back_to_its_own_ldl(monkeypatch):
    real = clarabel.DefaultSolver
    seen = []

    def without_faer(P, q, A, b, cones, opts):
        seen.append(opts.direct_solve_method)
        if opts.direct_solve_method == "faer":
            raise Exception('Bad settings: Bad value for field "direct_solve_method"')
        return real(P, q, A, b, cones, opts)

    monkeypatch.setattr(clarabel, "DefaultSolver", without_faer)
    z = _tiny(direct_solve_method="faer")
    assert seen == ["faer", "qdldl"]
    assert z[0] == pytest.approx(1.0, abs=1e-6)


def test_other_setting_errors_are_not_hidden(monkeypatch):
    def broken(*args):
        raise Exception("Bad settings: Bad value for field \"tol_gap_abs\"")

    monkeypatch.setattr(clarabel, "DefaultSolver", broken)
    with pytest.raises(Exception, match="tol_gap_abs"):
        _tiny(direct_solve_method="faer")
    with pytest.raises(Exception, match="tol_gap_abs"):
        _tiny()
