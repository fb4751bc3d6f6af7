"""``elgain simulate``: one closed-loop run of the nonlinear model, its peaks and bound checks."""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path
from typing import Any

from ..errors import ValidationError
from ..parsing import number, numbers, whole
from ._common import (
    Output,
    add_json_flag,
    add_locked_joints_flag,
    jsonable,
    model_from_args,
    output_directory,
)

ORDER = 30
EXAMPLE = ('elgain simulate --kp 15 --ki 15 --alpha0 2 --alpha1 32 --noise-std "sqrt(5e-3)" '
           '--disturbance "0.5*sin(t)" "-0.5*sin(2*t)" --out run')


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate",
        help="simulate the closed loop (model-free PID or PID + computed torque) on a model",
        description=(
            "Simulate the real nonlinear model M(q) qdd + C(q, qd) qd + g(q) = tau + d under "
            "the model-free PID (4.1)-(4.2), tau = alpha (K_I eps + K_P e + edot) with "
            "alpha = alpha0 + alpha1, or under PID + computed torque (5.2)-(5.3) with a "
            "nominal model (--controller pid-ctc, gains from --omega-c by the paper's rule "
            "K_D = 2 w_c, K_P = w_c^2, K_I = 2 w_c^3 -- marginally stable without model error -- "
            "or given as --kd/--kp/--ki). The controller runs at period --dt with zero-order "
            "hold (or continuously, --sampling continuous) and sees the velocity with Gaussian "
            "noise of standard deviation --noise-std (the paper's N(0, 5e-3) is a variance: "
            "--noise-std 0.0707); the plant is integrated by CasADi's RK4 integrator, the whole "
            "horizon being one compiled CasADi function. Reports ||x||_inf of the true state "
            "x = (eps, e, edot) and its parts, ||tau||_inf, ||Delta tau||_inf (change per "
            "period), ||w||_inf of (4.3) and ||w_eff||_inf, and for the model-free PID the "
            "certificate's sound ||x||_inf bounds at W = sup|w_eff|_2 with whether each held "
            "(exit code 3 if one did not). Real-robot effects: --delay-samples, --saturation at "
            "--torque-limit, --quantization (encoder counts), --velocity difference, --viscous "
            "and --coulomb friction (the bounds stay sound: w_eff carries them). --out DIR "
            "writes a figure, the time series (CSV) and the result (JSON)."
        ),
    )
    p.add_argument("--model", default="paper_2dof", metavar="NAME_OR_FILE",
                   help="the plant: built-in name, .toml model file or .urdf (default paper_2dof)")
    p.add_argument("--controller", default="pid", choices=("pid", "pid-ctc"),
                   help="model-free PID (default) or PID + computed torque")
    p.add_argument("--kp", metavar="K[,K...]",
                   help="diagonal of K_P (one number or one per joint)")
    p.add_argument("--ki", metavar="K[,K...]", help="diagonal of K_I")
    p.add_argument("--kd", metavar="K[,K...]", help="diagonal of K_D (pid-ctc with own gains)")
    p.add_argument("--alpha0", metavar="A", help="alpha0 of Theorem 2 (pid)")
    p.add_argument("--alpha1", metavar="A", help="alpha1 (pid); alpha = alpha0 + alpha1")
    p.add_argument("--omega-c", metavar="W",
                   help="pid-ctc: cut-off frequency w_c [rad/s] for the paper's gain rule")
    p.add_argument("--nominal", metavar="NAME_OR_FILE",
                   help="pid-ctc: the nominal model M^, C^, g^ (default paper_2dof_nominal "
                        "for paper_2dof)")
    p.add_argument("--reference", nargs="+", default=["paper"], metavar="EXPR",
                   help="'paper' (default) or one expression in t per joint")
    p.add_argument("--disturbance", nargs="+", metavar="EXPR",
                   help="d(t): one expression in t per joint [N m] (default none)")
    p.add_argument("--duration", default="8", metavar="SECONDS",
                   help="horizon, a whole multiple of --dt (default 8)")
    p.add_argument("--dt", default="0.001", metavar="SECONDS",
                   help="controller period (default 0.001)")
    p.add_argument("--noise-std", default="0", metavar="S",
                   help="velocity-noise standard deviation [rad/s], a number or an expression "
                        "such as sqrt(5e-3) (default 0)")
    p.add_argument("--position-noise-std", default="0", metavar="S",
                   help="position-noise standard deviation [rad] (default 0)")
    p.add_argument("--seed", default="0", metavar="K", help="noise seed (default 0)")
    p.add_argument("--sampling", default="zoh", choices=("zoh", "continuous"),
                   help="zero-order hold at --dt (default) or the continuous law")
    p.add_argument("--substeps", default="1", metavar="K",
                   help="RK4 steps per period (default 1)")
    p.add_argument("--out", metavar="DIR",
                   help="write simulation.png, series.csv and simulation.json here")
    add_effect_flags(p)
    add_locked_joints_flag(p)
    add_json_flag(p)
    p.set_defaults(run=run)


def add_effect_flags(p: argparse.ArgumentParser) -> None:
    """The real-robot effects of [spec.actuator] and [spec.friction] as options."""
    g = p.add_argument_group("real-robot effects (as [spec.actuator] and [spec.friction])")
    g.add_argument("--delay-samples", default="0", metavar="D",
                   help="controller periods between measurement and applied torque (default 0)")
    g.add_argument("--torque-limit", metavar="L[,L...]",
                   help="the drives' torque limit per joint [N m]; with --saturation the "
                        "applied torque is clipped there")
    g.add_argument("--saturation", action="store_true",
                   help="clip the applied torque at --torque-limit (peaks stay the commanded "
                        "torque's)")
    g.add_argument("--quantization", metavar="COUNTS[,COUNTS...]",
                   help="encoder counts per revolution (revolute) or per metre (prismatic)")
    g.add_argument("--velocity", default="measured", choices=("measured", "difference"),
                   help="the velocity the law sees: measured with --noise-std (default) or the "
                        "backward difference of the measured position")
    g.add_argument("--viscous", metavar="B[,B...]",
                   help="viscous friction per joint [N m s/rad], in the plant only")
    g.add_argument("--coulomb", metavar="F[,F...]",
                   help="Coulomb friction per joint [N m], smooth: F tanh(qd / v_s)")
    g.add_argument("--smoothing-velocity", default="0.01", metavar="V",
                   help="v_s of the smooth Coulomb model [rad/s] (default 0.01)")


def effects_from_args(args: argparse.Namespace, n: int) -> tuple[Any, Any]:
    """The Actuator and Friction the options describe (each error names its option)."""
    from ..simulate.effects import Actuator, Friction  # the stage loads when the command runs

    def per_joint(text: str | None, flag: str, check: str) -> list[float] | None:
        return None if text is None else numbers(text, flag, n=n, check=check, broadcast=True)

    limit = per_joint(args.torque_limit, "--torque-limit", "positive")
    if args.saturation and limit is None:
        raise ValidationError("--saturation", "a --torque-limit to clip at", "no limit")
    actuator = Actuator(delay_samples=whole(args.delay_samples, "--delay-samples"),
                        saturation=bool(args.saturation), torque_limit=limit,
                        quantization=per_joint(args.quantization, "--quantization", "positive"),
                        velocity=args.velocity)
    friction = Friction(viscous=per_joint(args.viscous, "--viscous", "nonnegative") or (),
                        coulomb=per_joint(args.coulomb, "--coulomb", "nonnegative") or (),
                        smoothing_velocity=number(args.smoothing_velocity,
                                                  "--smoothing-velocity", "positive"))
    return actuator, friction


def vector(text: str | None, field: str, n: int) -> list[float]:
    """A per-joint option: one number for every joint or n numbers."""
    if text is None:
        raise ValidationError(field, f"{n} comma-separated numbers (or one for every joint)",
                              "nothing", hint=f"give {field}")
    return numbers(text, field, n=n, broadcast=True)


def controller_from_args(args: argparse.Namespace, model: Any) -> Any:
    """The controller the options describe (validated, naming the option at fault)."""
    from ..model.load import load_model  # the stages load when the command runs
    from ..simulate.controllers import ComputedTorquePID, ModelFreePID

    n = model.n
    if args.controller == "pid":
        for flag, val in (("--omega-c", args.omega_c), ("--kd", args.kd),
                          ("--nominal", args.nominal)):
            if val is not None:
                raise ValidationError(flag, "no value with --controller pid (it is model-free)",
                                      val)
        kp, ki = vector(args.kp, "--kp", n), vector(args.ki, "--ki", n)
        if args.alpha0 is None or args.alpha1 is None:
            raise ValidationError("--alpha0" if args.alpha0 is None else "--alpha1",
                                  "a positive number (alpha = alpha0 + alpha1)", "nothing")
        return ModelFreePID.from_values(kp, ki, number(args.alpha0, "--alpha0"),
                                        number(args.alpha1, "--alpha1"))
    for flag, val in (("--alpha0", args.alpha0), ("--alpha1", args.alpha1)):
        if val is not None:
            raise ValidationError(flag, "no value with --controller pid-ctc (use --omega-c or "
                                  "--kd/--kp/--ki)", val)
    if args.nominal is None:
        if model.name != "paper_2dof":
            raise ValidationError("--nominal", "the nominal model of the computed torque",
                                  "nothing", hint="only paper_2dof has a default")
        nominal = load_model("paper_2dof_nominal")
    else:
        nominal = load_model(args.nominal)
    if args.omega_c is not None:
        if any(v is not None for v in (args.kd, args.kp, args.ki)):
            raise ValidationError("--omega-c", "either --omega-c or --kd/--kp/--ki, not both",
                                  args.omega_c)
        return ComputedTorquePID.paper_rule(number(args.omega_c, "--omega-c", "positive"),
                                            nominal)
    if args.kd is None and args.kp is None and args.ki is None:
        raise ValidationError("--omega-c", "a cut-off frequency [rad/s] or --kd/--kp/--ki",
                              "nothing")
    return ComputedTorquePID(nominal, vector(args.kd, "--kd", n), vector(args.kp, "--kp", n),
                             vector(args.ki, "--ki", n))


def write_outputs(result: Any, out: str | Path) -> list[str]:
    """simulation.png, series.csv, simulation.json in ``out``."""
    from ..outputs.plots import run_figure  # matplotlib loads only when files are asked for

    d = Path(out)
    try:
        d.mkdir(parents=True, exist_ok=True)
        files = [run_figure(result, d / "simulation.png")]
        with open(d / "series.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            n = result.q.shape[1]
            names = ["q", "q_d", "qd", "qd_d", "eps", "e", "edot", "tau"]
            if result.tau_applied is not None:
                names += ["tau_applied", "q_measured"]
            if result.w is not None:
                names += ["w", "w_eff"]
            w.writerow(["t"] + [f"{k}{i + 1}" for k in names for i in range(n)])
            cols = [getattr(result, k) for k in names]
            for k in range(result.t.size):
                w.writerow([f"{result.t[k]:.9g}"] + [f"{c[k, i]:.9g}" for c in cols
                                                     for i in range(n)])
        files.append(d / "series.csv")
        with open(d / "simulation.json", "w") as fh:
            json.dump(jsonable(result.to_dict()), fh, indent=2)
        files.append(d / "simulation.json")
    except OSError as exc:
        raise ValidationError("--out", "a writable directory", str(out), hint=str(exc)) from exc
    return [str(f) for f in files]


def run(args: argparse.Namespace) -> Output:
    from ..simulate.horizon import simulate  # the stage (CasADi) loads when the command runs

    out = output_directory(args.out)
    model = model_from_args(args)
    controller = controller_from_args(args, model)
    actuator, friction = effects_from_args(args, model.n)
    reference = "paper" if args.reference == ["paper"] else list(args.reference)
    result = simulate(
        model, controller, reference, number(args.duration, "--duration", "positive"),
        number(args.dt, "--dt", "positive"), disturbance=args.disturbance,
        noise_std=number(args.noise_std, "--noise-std", "nonnegative"),
        position_noise_std=number(args.position_noise_std, "--position-noise-std",
                                  "nonnegative"),
        seed=whole(args.seed, "--seed"), sampling=args.sampling,
        substeps=whole(args.substeps, "--substeps", 1), actuator=actuator, friction=friction)
    data = result.to_dict()
    text = result.summary()
    if out is not None:
        files = write_outputs(result, out)
        data["files"] = files
        text += "\n  wrote: " + ", ".join(files)
    if result.diverged:
        return Output(data=data, text=text, exit_code=3,
                      message=f"diverged at t = {result.diverged_at:.4g} s")
    violated = [b["method"] for b in result.x_bound if b["held"] is False]
    return Output(data=data, text=text, exit_code=3 if violated else 0,
                  message=(f"sound bound(s) violated in simulation: {', '.join(violated)} "
                           "(a bug in a bound or in the simulation)") if violated else "")
