"""The result of a design: :class:`GainDesign`, its JSON record and its readable report."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from ..errors import SpecificationInfeasible
from ..gains import PIDGains
from .constraints import ActiveConstraint
from .limits import LimitCheck, LimitKind
from .problem import DesignProblem
from .spec import _DEFAULT_GAIN_BOX, PerformanceSpec
from .validation import Validation, _label

__all__ = ["ClosedLoopNotProved", "DesignNotAccepted", "GainDesign", "TargetNotMet", "gain_box",
           "gain_box_text"]


@dataclass(frozen=True, eq=False)
class GainDesign:
    """Designed gains with their certificate, validation run and active constraints.

    Attributes
    ----------
    gains : PIDGains
    objective : str
    certificate : Certificate
        :func:`elgain_opt.certify.certificate.certify` of the gains on the spec's model.
    validated : Validation
        The out-of-sample validation: every run, the worst case per limit, the worst run.
    active_constraints : tuple of ActiveConstraint
        Limits and bounds tight at the solution (name, kind, value, limit).
    solution : dict
        Solver record: objective value, IPOPT status and iterations, time, extras.
    backoff : list of dict
        Back-off steps taken because the validation run broke a limit (empty if none).
    notes : list of str
    problem : DesignProblem
    timings : dict
    proof : ProofScenario
        What the closed-loop certificate assumed (and what it does not cover).
    """

    gains: PIDGains
    objective: str
    certificate: Any
    validated: Validation
    active_constraints: tuple[ActiveConstraint, ...]
    solution: dict[str, Any]
    backoff: list[dict[str, Any]]
    notes: list[str]
    problem: DesignProblem
    timings: dict[str, float]
    proof: Any = None

    @property
    def validation(self) -> dict[str, Any]:
        """The validation record (JSON-ready): the worst case over the runs, ``limits``,
        ``all_limits_met``, ``guarantee``, ``replay``."""
        return self.validated.to_dict(self.problem, self.gains)

    @property
    def result(self) -> Any:
        """The worst validation run's :class:`~elgain_opt.simulate.horizon.SimulationResult`."""
        return self.validated.result

    @property
    def missed_targets(self) -> tuple[LimitCheck, ...]:
        """The [spec.targets] values the validation does not reach."""
        return tuple(c for c in self.validated.limits
                     if c.kind is LimitKind.TARGET and not c.met)

    @property
    def targets_met(self) -> bool:
        return not self.missed_targets

    @property
    def proved(self) -> bool:
        """The closed-loop certificate proved the loop (for :attr:`proof`'s scenario)."""
        cl = self.certificate.closed_loop
        return cl is not None and cl.proved

    @property
    def status(self) -> str:
        """One line: what holds (closed-loop proof, certificate, limits, targets) and what not."""
        cl = self.certificate.closed_loop
        if cl is None:
            loop = "closed loop NOT CERTIFIED"
        elif cl.proved:
            loop = f"closed loop proved (a priori ||x||_inf <= {cl.bounds.x_inf:.4g})"
        else:
            loop = f"CLOSED LOOP {cl.status.value.upper().replace('_', ' ')}"
        cert = "certificate holds" if self.certificate.holds else "certificate does NOT hold"
        head = f"{loop}; {cert}"
        if self.targets_met:
            return f"{head}; validated: every limit and target met"
        return "TARGET NOT MET: " + "; ".join(
            f"{c.name} = {c.value:.5g} > {c.limit:.5g}" for c in self.missed_targets) + \
            f" ({head}; validated: every actuator limit met)"

    @property
    def kp(self) -> list[float]:
        return self.gains.kp.tolist()

    @property
    def ki(self) -> list[float]:
        return self.gains.ki.tolist()

    @property
    def alpha0(self) -> float:
        return self.gains.alpha0

    @property
    def alpha1(self) -> float:
        return self.gains.alpha1

    @property
    def alpha(self) -> float:
        return self.gains.alpha

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready, the keys of docs/architecture.md first."""
        std = self.gains.standard_pid()
        return {
            "kp": self.kp, "ki": self.ki, "alpha0": self.alpha0, "alpha1": self.alpha1,
            "objective": self.objective,
            "status": self.status, "targets_met": self.targets_met, "proved": self.proved,
            "proof": None if self.proof is None else self.proof.to_dict(),
            "certificate": self.certificate.to_dict(),
            "validation": self.validation,
            "active_constraints": [a.to_dict() for a in self.active_constraints],
            "alpha": self.alpha,
            "standard_pid": {"p": std.p.tolist(), "i": std.i.tolist(), "d": std.d.tolist()},
            "model": self.problem.model.name, "n": self.problem.n,
            "solution": self.solution, "backoff": self.backoff, "notes": self.notes,
            "torque_model": self.problem.describe_model(),
            "predicted": self.problem.predicted_peaks(self.gains),
            "seeds": {"validation": self.validated.settings["seeds"],
                      "design": self.solution.get("design_seed")},
            "gain_box": gain_box(self.problem.spec),
            "spec": self.problem.spec.to_dict(), "timings": self.timings,
        }

    def summary(self) -> str:
        """Readable report."""
        g, c, v = self.gains, self.certificate, self.validated
        p = self.problem
        std = g.standard_pid()

        def vec(a: Sequence[float], fmt: str = ".4g") -> str:
            return "[" + ", ".join(format(float(x), fmt) for x in a) + "]"

        lines = [f"gain design for {p.model.name} ({p.n} joints), objective {self.objective!r}",
                 f"  {self.status}",
                 f"  {gain_box_text(p.spec)}",
                 f"  K_P = diag{vec(g.kp)}   K_I = diag{vec(g.ki)}",
                 f"  alpha = alpha0 + alpha1 = {g.alpha0:g} + {g.alpha1:.4g} = {g.alpha:.4g}",
                 f"  standard PID per joint: p = {vec(std.p)}, i = {vec(std.i)}, "
                 f"d = {vec(std.d)}",
                 f"  solver: {self.solution['objective_name']} = "
                 f"{self.solution['objective']:.6g} ({self.solution['solver']} "
                 f"{self.solution['status']}, "
                 f"{self.solution['iterations']} iterations, {self.solution['time']:.3g} s)",
                 "certificate:",
                 f"  lambda_min(T) = {c.lambda_min_T:.6g}, paper's measure "
                 f"sqrt(1/(alpha1 lambda_min(T))) = {c.paper_measure:.4f}, ISS (Theorem 1): "
                 f"{'yes' if c.iss else 'NO'}, exact re-check: "
                 f"{'verified' if c.exact_verified else 'NOT verified'}"]
        cl = c.closed_loop
        if cl is not None:
            lines.append(f"  {cl.summary()}")
        if self.proof is not None:
            pr = self.proof
            lines.append(f"    proved for: {pr.reference.describe()}, |d(t)|_2 <= "
                         f"{pr.disturbance_bound:.4g} N m, zero-order hold at dt = {pr.dt:g} s, "
                         f"{pr.horizon:g} s; not in the proof (the validation runs cover it): "
                         + (", ".join(pr.uncovered) or "nothing"))
        for b in v.x_bound or ():
            lines.append(f"  sound ||x||_inf bound ({b['method']}) at W = {b['W']:.4g} (the "
                         f"worst run): {b['x']:.4g} -- {'held' if b['held'] else 'VIOLATED'}")
        if v.bounds_held is not None:
            lines.append(f"  sound bounds at each run's own W: "
                         f"{'held on every run' if v.bounds_held else 'VIOLATED on a run'}")
        m = v.metrics
        gu = v.guarantee(p)
        lines.append(f"validation: {len(v.runs)} runs over T_v = {v.horizon:g} s "
                     f"({v.horizon / p.spec.duration:g} x the design duration) of the scenario "
                     f"set ({', '.join(v.settings['scenarios'])}), each with a fresh noise seed "
                     f"({v.settings['noise']}; disturbance {v.settings['disturbance']}; "
                     f"{v.settings['effects']}):")
        lines.append(f"  worst ||x||_inf = {m['x_inf']:.5f} ({_label(v.worst.scenario)}; eps "
                     f"{m['eps_inf']:.5f}, e {m['e_inf']:.5f}, edot {m['edot_inf']:.5f} over "
                     "all runs)")
        for item in v.limits:
            lines.append(f"  {item.name:<28} {item.value:10.4f} <= {item.limit:<8.4g}"
                         f" {'met' if item.met else 'BROKEN'} ({100 * item.ratio:.1f}%; worst: "
                         f"{item.scenario})")
        lines.append(f"  guarantee: {gu['statement']}")
        lines.append(f"  replay the worst run ({_label(v.worst.scenario)}): "
                     f"{v.replay()['command']} (files of --out DIR)")
        lines.append("active constraints at the solution:")
        if not self.active_constraints:
            lines.append("  none []")
        for a in self.active_constraints:
            extra = ""
            if a.value is not None and a.limit is not None:
                extra = f": {a.value:.4g} vs {a.limit:.4g}"
            lines.append(f"  {a.name} [{a.kind.value}]{extra}")
        if self.solution.get("at_box_bounds"):
            lines.append("  at the box without binding: " + "; ".join(
                self.solution["at_box_bounds"]))
        for note in self.notes:
            lines.append(f"note: {note}")
        return "\n".join(lines)


def gain_box(spec: PerformanceSpec) -> dict[str, Any]:
    """The search box of the gains and whether each range is the default (not in the spec)."""
    out: dict[str, Any] = {}
    for key in ("kp", "ki", "alpha1"):
        lo, hi = getattr(spec, f"{key}_bounds")
        out[key] = {"range": [lo, hi], "default": (lo, hi) == _DEFAULT_GAIN_BOX[key]}
    out["margin"] = spec.margin
    return out


def gain_box_text(spec: PerformanceSpec) -> str:
    """``search box (spec.gains): K_P in [1, 100], ...`` with the defaults marked."""
    box = gain_box(spec)
    parts = [f"{label} in [{box[key]['range'][0]:g}, {box[key]['range'][1]:g}]"
             + (" (default)" if box[key]["default"] else "")
             for key, label in (("kp", "K_P"), ("ki", "K_I"), ("alpha1", "alpha1"))]
    return (f"search box (spec.gains): {', '.join(parts)}; K_P^2 >= (2 + {spec.margin:g}) K_I")


class DesignNotAccepted(SpecificationInfeasible):
    """A design that meets every actuator limit in validation but is not accepted (exit 3);
    ``design`` holds its gains, certificate and validation, which the CLI still writes,
    marked with :attr:`GainDesign.status`."""

    design: GainDesign


class TargetNotMet(DesignNotAccepted):
    """Every actuator limit is met but a [spec.targets] value is missed."""

    def __init__(self, design: GainDesign):
        self.design = design
        worst = max(design.missed_targets, key=lambda c: c.ratio)
        obj = design.objective
        super().__init__(worst.name, worst.value, worst.limit,
                         f"objective {obj!r} reaches {worst.value:.5g} on the validation run"
                         + ("" if obj == "tracking" else
                            "; objective 'tracking' minimises the simulated ||x||_inf directly"))


class ClosedLoopNotProved(DesignNotAccepted):
    """The closed-loop certificate did not prove the design's loop (issue 13: only proved gains
    are returned); the message names what blocked the proof."""

    def __init__(self, design: GainDesign):
        self.design = design
        cl = design.certificate.closed_loop
        self.binding = "closed_loop"
        self.best = math.nan if cl is None or cl.failed_by is None else float(cl.failed_by)
        self.limit = 0.0
        what = "not computed" if cl is None else cl.summary()
        Exception.__init__(self, f"specification cannot be met: the closed loop is not proved "
                                 f"({what}); gains are accepted only with a proof: the "
                                 "validated gains are kept (this error's .design; the CLI "
                                 "prints and writes them), marked proved = false")
