"""Only proved gains: the closed-loop certificate of a design, for the design's own scenario."""

from __future__ import annotations

import numpy as np
import pytest

import elgain_opt as eo
from elgain_opt.certify.closed_loop import closed_loop_certificate
from elgain_opt.design.problem import prepare
from elgain_opt.design.proof import proof_scenario


def test_the_paper_design_is_proved_for_its_own_scenario(paper):
    """Reference over T_v, a sound bound on |d|_2, the zero-order hold at the spec's period:
    the certificate the design reports is the one computed independently for that scenario."""
    cl = paper.certificate.closed_loop
    assert paper.proved and cl.proved and cl.exact_verified
    sc = paper.proof
    assert sc.dt == paper.problem.spec.period and sc.horizon == paper.validated.horizon
    again = closed_loop_certificate(paper.gains, paper.problem.model, reference=sc.reference,
                                    disturbance_bound=sc.disturbance_bound, dt=sc.dt,
                                    horizon=sc.horizon)
    assert again.proved and again.bounds.x_inf == pytest.approx(cl.bounds.x_inf, rel=1e-9)
    # the a priori bound holds in every validation run (noise is outside the proof, yet small)
    assert max(r.x_inf for r in paper.validated.runs) <= cl.bounds.x_inf
    assert "measurement noise (the proof is of the noise-free loop)" in sc.uncovered


def test_the_disturbance_bound_is_sound_and_not_loose(problem):
    """D >= sup_t |d(t)|_2 on a fine grid over T_v, and below the naive sum of amplitudes."""
    sc = proof_scenario(problem)
    t = np.linspace(0.0, problem.horizon, 200_001)
    sampled = float(np.linalg.norm(problem.disturbance.evaluate(t), axis=1).max())
    assert sampled <= sc.disturbance_bound <= 1.05 * sampled
    assert sc.disturbance_bound < np.hypot(0.5, 0.5)


def test_what_the_proof_does_not_cover_is_said():
    p = prepare(eo.PerformanceSpec.from_toml(eo.example_path("arm7_real.toml")))
    un = " ".join(proof_scenario(p).uncovered)
    for what in ("delay", "saturation", "encoder", "differenced velocity", "friction",
                 "uncertain plants"):
        assert what in un, what
