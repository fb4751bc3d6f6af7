"""``elgain design [SPEC.toml]``: gains from a performance specification (the main job)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from ..errors import ValidationError
from ..parsing import number, whole
from ._common import Output, add_json_flag, jsonable, output_directory

ORDER = 50
EXAMPLE = "elgain design --out d"

_OBJECTIVES = ("paper", "bound", "tracking")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "design",
        help="design certified PID gains from a performance specification (TOML)",
        description=(
            "Design diagonal K_P, K_I and alpha1 (alpha0 from the spec) of the model-free PID "
            "(4.1)-(4.2), tau = alpha (K_I eps + K_P e + edot), for a performance specification: "
            "the robot, the trajectory, the controller period, per-joint torque and torque-rate "
            "limits, measurement noise, disturbance, gain bounds, objective and optional targets "
            "(see examples/paper_2dof.toml; with no argument the shipped paper example is used). "
            "Objectives (CasADi + IPOPT): 'paper' maximises alpha1 lambda_min(T) (Section 4.2); "
            "'bound' minimises the sound level-set bound on ||x||_inf; 'tracking' minimises the "
            "mean simulated ||x||_inf of design runs over the validation horizon (noise-free "
            "and on a design seed), starting from the 'paper' solution. Torque limits enter "
            "through a stated torque model (inverse dynamics along the reference plus the "
            "measurement noise times alpha, over the validation horizon, at a design "
            "confidence). Every result is certified (Theorems 1-2, SDPs, exact re-check, sound "
            "peak bounds) and validated out of sample: 20 runs with fresh noise seeds over "
            "twice the spec's duration; if a run breaks a limit alpha1 is backed off until "
            "none does. The report names each limit's worst run, the command that replays it "
            "and what is guaranteed over what horizon. "
            "--out DIR writes the worst validation run's plot, gains.json and gains.yaml (standard "
            "per-joint PID gains p = alpha K_P, i = alpha K_I, d = alpha) and design.json. "
            "Progress goes to stderr. Exit code 3 when the specification cannot be met (the "
            "message names the binding limit and the best value reached; when only a "
            "[spec.targets] value is missed, the certified best gains are still printed and "
            "written, marked 'TARGET NOT MET'), 2 for a malformed specification."
        ),
    )
    p.add_argument("spec", nargs="?", metavar="SPEC.toml",
                   help="the specification (default: the shipped examples/paper_2dof.toml)")
    p.add_argument("--objective", choices=_OBJECTIVES,
                   help="override the spec's objective")
    p.add_argument("--out", metavar="DIR",
                   help="write validation.png, gains.json, gains.yaml and design.json here")
    p.add_argument("--confidence", default="0.99", metavar="P",
                   help="probability (torque model) that one run over the validation horizon "
                        "(a fresh noise draw) meets every limit (default 0.99)")
    p.add_argument("--validation-seed", metavar="K",
                   help="noise seed of the first validation run (default: the spec's seed + 1; "
                        "the runs take consecutive seeds)")
    p.add_argument("--metric", choices=("x", "e"), default="x",
                   help="what 'tracking' minimises: ||x||_inf (default) or ||e||_inf")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    add_json_flag(p)
    p.set_defaults(run=run)


def _progress(quiet: bool):
    t0 = time.perf_counter()

    def say(msg: str) -> None:
        if not quiet:
            print(f"[{time.perf_counter() - t0:6.1f} s] {msg}", file=sys.stderr, flush=True)

    return say


def run(args: argparse.Namespace) -> Output:
    from ..design.gain_design import design  # the stages load when the command runs
    from ..design.result import DesignNotAccepted
    from ..design.spec import PerformanceSpec

    confidence = number(args.confidence, "--confidence")
    if not 0.5 <= confidence < 1:
        raise ValidationError("--confidence", "a probability in [0.5, 1)", args.confidence)
    seed = (None if args.validation_seed is None
            else whole(args.validation_seed, "--validation-seed"))
    spec = PerformanceSpec.from_toml(args.spec)
    out = output_directory(args.out)  # before the work, not after it
    missed = None
    try:
        result = design(spec, objective=args.objective, progress=_progress(args.quiet),
                        confidence=confidence, validation_seed=seed, tracking_metric=args.metric)
    except DesignNotAccepted as exc:  # validated gains (target missed / loop not proved): kept
        result, missed = exc.design, exc
    data = result.to_dict()
    text = result.summary()
    if out is not None:
        files = _write(result, data, out)
        data["files"] = files
        text += "\nwrote " + ", ".join(files)
    if missed is not None:
        return Output(data=data, text=text, exit_code=3, message=str(missed))
    return Output(data=data, text=text)


def _write(result, data: dict, out: Path) -> list[str]:
    from ..outputs.export import write_gains  # yaml and matplotlib load only for --out
    from ..outputs.plots import run_figure

    files = [str(f) for f in write_gains(result, out)]
    if result.result is not None:
        v = result.validation
        res = result.result.metrics
        title = (f"{result.problem.model.name}: {result.objective} design, worst of "
                 f"{v['runs']} validation runs ({v['worst']['scenario']}): ||x||_inf = "
                 f"{res['x_inf']:.4g}, ||tau||_inf = {res['tau_inf']:.4g} N m, "
                 f"||Delta tau||_inf = {res['dtau_inf']:.4g} N m")
        files.append(str(run_figure(result.result, out / "validation.png", title)))
    replay = out / result.validated.replay()["file"]  # the worst validation run, replayable
    replay.write_text(json.dumps(jsonable(result.validated.replay()["spec"]), indent=2) + "\n",
                      encoding="utf-8")
    files.append(str(replay))
    path = out / "design.json"
    try:
        path.write_text(json.dumps(jsonable(data), indent=2, allow_nan=False) + "\n",
                        encoding="utf-8")
    except OSError as exc:
        raise ValidationError("--out", "a writable directory", str(out),
                              hint=exc.strerror) from None
    files.append(str(path))
    return files
