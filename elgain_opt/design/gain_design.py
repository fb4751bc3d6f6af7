"""Gain design from a performance specification: ``design(spec) -> GainDesign``.

Three objectives, each a CasADi NLP solved by IPOPT over the diagonals of K_P, K_I and alpha1
(alpha0 fixed by the spec), in logarithmic variables (:mod:`elgain_opt.design.nlp`):

``paper`` (Section 4.2, :mod:`~elgain_opt.design.paper_nlp`)
    maximise alpha1 lambda_min(T) (Theorem 2), i.e. minimise the paper's measure
    sqrt(1 / (alpha1 lambda_min(T))), with lambda_min(T) through an exact epigraph.
``bound`` (:mod:`~elgain_opt.design.bound_nlp`)
    minimise the sound level-set bound on ||x||_inf at the modelled W.
``tracking`` (:mod:`~elgain_opt.design.tracking_slp`)
    minimise the mean simulated ||x||_inf (or ||e||_inf) of the nonlinear closed loop over
    design runs (their own noise seeds, the validation horizon), started from the ``paper``
    solution.

Constraints shared by all objectives (:meth:`~elgain_opt.design.nlp.GainVariables.shared`):
K_P,i^2 >= (2 + margin) K_I,i (the condition of (4.2), with room); the torque model of
:mod:`elgain_opt.design.torque_model` for every torque and torque-rate limit at the design
confidence (its noise-free torque a_k is refined once from a noise-free simulation at the first
solution, :func:`~elgain_opt.design.problem.refine_load`); and the loop guards of
:mod:`elgain_opt.design.guards`.

:func:`design` runs these steps, each returning a small frozen value: the request
(:class:`DesignRequest`), the problem (:func:`~elgain_opt.design.problem.prepare`), the
objective's stages (:class:`Outcome`: solution, gains after the back-off, validation run), the
certificate, the targets check, and the :class:`~elgain_opt.design.result.GainDesign`. Every
result is certified (:func:`elgain_opt.certify.certificate.certify`) and validated by a fresh
simulations on fresh noise seeds over the validation horizon
(:mod:`~elgain_opt.design.validation`; ``tracking`` optimises on seeds no validation run uses).
If a validation run breaks a limit -- the torque model is an approximation -- alpha1 is scaled
down until the run meets every limit (:func:`~elgain_opt.design.validation.back_off`). A
specification that cannot be met raises :class:`~elgain_opt.errors.SpecificationInfeasible`
naming the binding limit and the best value reached; gains that break a limit in the validation
run are never returned.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from ..errors import ValidationError
from ..model.euler_lagrange import EulerLagrangeModel
from .bound_nlp import solve_bound
from .constraints import ActiveConstraint, ConstraintKind
from .nlp import Solution
from .paper_nlp import solve_paper
from .problem import DEFAULT_CONFIDENCE, DesignProblem, prepare, refine_load
from .proof import certify_design, proof_scenario
from .psd import psd3_minors
from .result import ClosedLoopNotProved, GainDesign, TargetNotMet
from .spec import OBJECTIVES, PerformanceSpec
from .validation import (
    BackOff,
    Validation,
    back_off,
    reseeded,
    run_scenarios,
)
from .validation_plan import ValidationPlan

__all__ = ["PAPER_HAND_PICKED", "DesignProblem", "GainDesign", "design", "prepare",
           "psd3_minors"]

Progress = Callable[[str], None]

#: Paper's hand-picked gains of Section 5 (for comparison only; never a computed result).
PAPER_HAND_PICKED = {"kp": 15.0, "ki": 15.0, "alpha0": 2.0, "alpha1": 32.0}


def _quiet(_: str) -> None:
    return None


@dataclass(frozen=True)
class DesignRequest:
    """What was asked: the spec (with its objective set) and the tracking metric."""

    spec: PerformanceSpec
    objective: str
    tracking_metric: str


@dataclass(frozen=True, eq=False)
class Outcome:
    """An objective's result after validation: its solution, the validated gains and run."""

    solution: Solution
    validated: Validation
    problem: DesignProblem
    backoff: tuple[dict[str, Any], ...] = ()
    extra: dict[str, Any] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    #: the paper solution this outcome started from (validated, or still to validate), for
    #: when this outcome's loop cannot be proved
    paper: Outcome | tuple[DesignProblem, Solution] | None = None

    @property
    def gains(self) -> Any:
        return self.solution.gains


def _request(spec: PerformanceSpec | str | None, objective: str | None,
             tracking_metric: str) -> DesignRequest:
    if spec is None or isinstance(spec, str):
        spec = PerformanceSpec.from_toml(spec)
    if not isinstance(spec, PerformanceSpec):
        raise ValidationError("spec", "a PerformanceSpec or a TOML path", type(spec).__name__)
    obj = spec.objective if objective is None else objective
    if obj not in OBJECTIVES:
        raise ValidationError("objective", f"one of {list(OBJECTIVES)}", obj)
    if tracking_metric not in ("x", "e"):
        raise ValidationError("tracking_metric", "'x' or 'e'", tracking_metric)
    return DesignRequest(replace(spec, objective=obj), obj, tracking_metric)


def _validated(p: DesignProblem, sol: Solution, stage: str, say: Progress,
               extra: dict[str, Any] | None = None) -> Outcome:
    """Back off the solution's alpha1 until its validation run meets every actuator limit."""
    bo: BackOff = back_off(p, sol.gains, say)
    return Outcome(replace(sol, gains=bo.gains), bo.validation, p,
                   tuple(st.to_dict(stage) for st in bo.steps), dict(extra or {}))


def _paper_stage(p: DesignProblem, timings: dict[str, float]) -> tuple[DesignProblem, Solution]:
    """``paper`` with its fixed-point step: solve, refine the torque load, solve again."""
    t0 = time.perf_counter()
    sol = solve_paper(p)
    p = refine_load(p, sol.gains)
    sol = solve_paper(p)
    timings["solve_paper"] = time.perf_counter() - t0
    return p, sol


def _bound_stage(p: DesignProblem, start: Solution, say: Progress, timings: dict[str, float]
                 ) -> tuple[DesignProblem, Solution, dict[str, Any]]:
    """``bound`` from the paper solution, with W calibrated once on the design seed."""
    t0 = time.perf_counter()
    say("design: solving the bound objective (min level-set ||x||_inf bound)")
    sol = solve_bound(p, start=start.gains)
    p = refine_load(p, sol.gains)
    sol = solve_bound(p, start=sol.gains)
    extra: dict[str, Any] = {}
    # refine W once from a simulation at the solution (on the design seed, not the validation
    # one)
    run = run_scenarios(p, sol.gains, reseeded(p, [p.spec.noise_seed])[:1])[0]
    if run.finite:
        W_pred = float(p.w_model(sol.gains.alpha, sol.gains.kp, sol.gains.ki))
        W_sim = float(run.w_eff_sup2)
        offset = W_sim - W_pred
        extra["W_calibration"] = {"predicted": W_pred, "simulated": W_sim, "offset": offset}
        if abs(offset) > 0.02 * W_pred:
            say(f"design: W model {W_pred:.4g} vs simulated {W_sim:.4g}: re-solving with the "
                "simulated offset")
            sol = solve_bound(p, start=sol.gains, w_offset=offset)
    timings["solve_bound"] = time.perf_counter() - t0
    return p, sol, extra


def _tracking_stage(p: DesignProblem, paper: Outcome, metric: str, say: Progress,
                    timings: dict[str, float]) -> Outcome:
    """``tracking`` from the validated paper gains; the paper gains stay if it validates worse."""
    from .tracking_slp import solve_tracking

    t0 = time.perf_counter()
    say(f"design: tracking objective from the paper solution (design runs over {p.horizon:g} s "
        "on their own noise seeds; SLP with sensitivities of the compiled simulation)")
    if paper.backoff:  # the torque model was optimistic above the backed-off alpha: stay below
        p = replace(p, alpha_cap=(paper.gains.alpha, "a validation run broke "
                                  + ", ".join(paper.backoff[-1]["reason"]) + " above it"))
    # the closed-loop proof shifts the integrator by ID / (alpha K_I): it fails for gains whose
    # K_I falls well below a proved start's, so tracking keeps them
    p = replace(p, ki_floor=(tuple(paper.gains.ki.tolist()), "the paper start's: the "
                             "closed-loop proof's shifted integrator grows as K_I falls"))
    sol_t = solve_tracking(p, paper.gains, metric=metric, progress=say)
    timings["solve_tracking"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    tracked = _validated(p, sol_t, "tracking", say)
    timings["validate_tracking"] = time.perf_counter() - t0
    key = "x_inf" if metric == "x" else "e_inf"
    extra = {"paper_start": {"gains": paper.gains.to_dict(),
                             "validation_" + key: paper.validated.metrics[key]}}
    if tracked.validated.metrics[key] <= paper.validated.metrics[key]:
        return replace(tracked, backoff=paper.backoff + tracked.backoff, extra=extra,
                       paper=paper)
    note = (f"tracking's gains gave ||{metric}||_inf = {tracked.validated.metrics[key]:.5g} "
            f"on the validation runs, worse than its paper start "
            f"({paper.validated.metrics[key]:.5g}); the start is returned")
    extra["tracked"] = {"gains": tracked.gains.to_dict(), "objective": sol_t.objective,
                        "validation_" + key: tracked.validated.metrics[key]}
    return Outcome(replace(sol_t, gains=paper.gains, objective=sol_t.extra["start_metric"]),
                   paper.validated, p, paper.backoff, extra, (note,))


def _solve(req: DesignRequest, p: DesignProblem, say: Progress,
           timings: dict[str, float]) -> Outcome:
    """The requested objective, validated (``paper`` always runs first: it is the start)."""
    say("design: solving the paper objective (max alpha1 lambda_min(T)) with IPOPT")
    p, sol = _paper_stage(p, timings)
    p_paper, sol_paper = p, sol
    extra: dict[str, Any] = {}
    if req.objective == "bound":
        p, sol, extra = _bound_stage(p, sol, say, timings)
    say(f"design: validating ({len(p.scenarios.scenarios)} runs with fresh noise seeds over "
        f"{p.horizon:g} s)")
    t0 = time.perf_counter()
    stage = "paper" if req.objective == "tracking" else req.objective
    out = _validated(p, sol, stage, say, extra)
    timings["validate"] = time.perf_counter() - t0
    if req.objective == "tracking":
        out = _tracking_stage(p, out, req.tracking_metric, say, timings)
    elif req.objective == "bound":
        out = replace(out, paper=(p_paper, sol_paper))
    return out


def _certify(p: DesignProblem, out: Outcome, sdp: bool, say: Progress,
             timings: dict[str, float]) -> tuple[Any, Validation]:
    """The certificate of the validated gains (the closed loop proved for the design's
    scenario first, :mod:`~elgain_opt.design.proof`), and the runs with their sound bounds
    checked."""
    t0 = time.perf_counter()
    say("design: certifying (closed loop, Theorems 1-2, SDPs, exact re-check, sound bounds)")
    cert = certify_design(p, out.gains, sdp)
    timings["certify"] = timings.get("certify", 0.0) + time.perf_counter() - t0
    return cert, out.validated.with_bounds(cert)


def _proved_outcome(out: Outcome, sdp: bool, say: Progress, timings: dict[str, float]
                    ) -> tuple[Outcome, Any, Validation]:
    """The outcome, certified; if its closed loop is not proved, the paper solution it started
    from when that one is (only proved gains are returned)."""
    cert, run = _certify(out.problem, out, sdp, say, timings)
    if cert.closed_loop is None or cert.closed_loop.proved or out.paper is None:
        return out, cert, run
    paper = out.paper
    if not isinstance(paper, Outcome):
        paper = _validated(paper[0], paper[1], "paper", say)
    say("design: the closed loop of these gains is not proved; certifying the paper solution")
    cert_p, run_p = _certify(paper.problem, paper, sdp, say, timings)
    if not cert_p.closed_loop.proved:
        return out, cert, run
    note = (f"the {out.solution.objective_name!r} gains' closed loop is not proved "
            f"({cert.closed_loop.summary()}); the paper solution, proved, is returned")
    return replace(paper, notes=(*paper.notes, note), extra={**out.extra, **paper.extra}), \
        cert_p, run_p


def _near_limits(run: Validation) -> list[ActiveConstraint]:
    """Limits the validation run reaches within 5 % (reported as active, not imposed)."""
    return [ActiveConstraint(c.name, ConstraintKind.VALIDATION, value=c.value, limit=c.limit,
                             joint=c.joint)
            for c in run.limits if c.met and c.ratio >= 0.95]


def design(spec: PerformanceSpec | str | None = None, *, objective: str | None = None,
           progress: Progress | None = None, model: EulerLagrangeModel | None = None,
           inertia: tuple[Any, Any] | None = None, confidence: float = DEFAULT_CONFIDENCE,
           stability_factor: float = 2.0, validation_seed: int | None = None,
           tracking_metric: str = "x", certify_sdp: bool = True,
           validation: ValidationPlan | None = None) -> GainDesign:
    """Design gains for a performance specification (see the module docstring).

    Parameters
    ----------
    spec : PerformanceSpec, path or None
        The specification (None: the shipped ``paper_2dof.toml``).
    objective : {"paper", "bound", "tracking"}, optional
        Overrides ``spec.objective``.
    progress : callable, optional
        Called with one line of text per stage (the CLI prints them on stderr).
    model : EulerLagrangeModel, optional
        The model, if already loaded (else ``spec.model`` is loaded).
    inertia : (m_lo, m_hi), optional
        Inertia bounds (numbers or ``Bound`` objects) instead of
        :func:`elgain_opt.model.properties.inertia_bounds`.
    confidence : float
        Probability, under the torque model, that one run over the validation horizon (a
        fresh noise draw) meets every limit (default 0.99).
    stability_factor : float
        f of the stability guard alpha K_P,i >= f m^* K_I,i.
    validation_seed : int, optional
        Noise seed of the first validation run (default ``spec.noise_seed + 1``; the runs
        take consecutive seeds).
    tracking_metric : {"x", "e"}
        What ``tracking`` minimises: ||x||_inf or ||e||_inf.
    certify_sdp : bool
        Include the SDP certificates (cvxpy + Clarabel) and the SDP peak bound.
    validation : ValidationPlan, optional
        Horizon factor, runs and confidence of the validation (default: T_v = 2 x duration,
        20 runs, 95 %); ``validation_seed`` sets its first seed.

    Returns
    -------
    GainDesign

    Raises
    ------
    SpecificationInfeasible
        The spec cannot be met (names the binding limit and the best value reached).
    ClosedLoopNotProved
        (A SpecificationInfeasible.) The closed-loop certificate did not prove the loop of the
        design (nor of its paper start); ``.design`` holds the validated gains and the
        certificate naming what blocked the proof.
    TargetNotMet
        (A SpecificationInfeasible.) Every actuator limit is met but a [spec.targets] value is
        not; ``.design`` holds the certified, validated best gains.
    ValidationError
        Malformed input.
    """
    say = progress or _quiet
    t_all = time.perf_counter()
    req = _request(spec, objective, tracking_metric)
    say(f"design: loading {req.spec.model} and the torque the reference needs")
    plan = ValidationPlan() if validation is None else validation
    if validation_seed is not None:
        plan = replace(plan, first_seed=validation_seed)
    p = prepare(req.spec, model=model, inertia=inertia, confidence=confidence,
                stability_factor=stability_factor, plan=plan)
    timings = dict(p.timings)
    notes: list[str] = []
    if not (p.inertia[0].certified and p.inertia[1].certified):
        notes.append("inertia bounds are estimates, not proved: the design's guards use them, "
                     "the certificate says so")
    out = _solve(req, p, say, timings)
    notes += out.notes
    if out.backoff:
        notes.append(f"the validation run broke a limit; alpha1 was backed off in "
                     f"{len(out.backoff)} step(s) (see 'backoff')")
    out, cert, run = _proved_outcome(out, certify_sdp, say, timings)
    notes += [n for n in out.notes if n not in notes]
    if not cert.holds:
        notes.append("certificate: " + "; ".join(cert.failures()))
    timings["total"] = time.perf_counter() - t_all
    sol = out.solution
    solution = {"objective": sol.objective, "objective_name": sol.objective_name,
                "status": sol.status, "success": sol.success, "iterations": sol.iterations,
                "time": sol.time, **sol.extra, **out.extra}
    result = GainDesign(gains=out.gains, objective=req.objective, certificate=cert,
                        validated=run,
                        active_constraints=tuple(sol.active) + tuple(_near_limits(run)),
                        solution=solution, backoff=list(out.backoff), notes=notes,
                        problem=out.problem, timings=timings,
                        proof=proof_scenario(out.problem))
    if not result.proved:
        raise ClosedLoopNotProved(result)
    if not result.targets_met:
        raise TargetNotMet(result)
    return result
