"""Fixtures shared by the closed-loop certificate's tests."""

import pytest


@pytest.fixture
def direct_and_cvxpy(monkeypatch):
    """``solve(pb) -> (direct, via_cvxpy)``: the SDP of one problem posed to Clarabel directly,
    then through cvxpy with the direct form out of reach (the flag is read where the SDPs are
    posed, and the direct solver fails the test if called), both solved."""
    from elgain_opt.certify import loop_sdp

    def solve(pb):
        name = "_solve_decoupled" if pb.decoupled else "_solve_vertex"
        direct = getattr(loop_sdp, name)(pb)
        monkeypatch.setattr(loop_sdp, "_VIA_CVXPY", True)
        monkeypatch.setattr(loop_sdp, name, lambda pb: pytest.fail("not posed through cvxpy"))
        via_cvxpy = loop_sdp._solve_sdp(pb)
        monkeypatch.undo()
        assert "failed" not in direct and "failed" not in via_cvxpy
        return direct, via_cvxpy

    return solve
