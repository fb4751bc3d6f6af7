"""``elgain robustness SPEC.toml --gains gains.json``: the Monte Carlo study of given gains over
the specification's scenario set (:mod:`elgain_opt.design.scenarios`)."""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path
from typing import Any

from ..errors import ValidationError
from ..gains import as_gains
from ..parsing import whole
from ._common import Output, add_json_flag, jsonable, output_directory

ORDER = 55
EXAMPLE = "elgain robustness examples/paper_2dof.toml --gains d/gains.json --runs 200 --out r"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "robustness",
        help="Monte Carlo study of given gains over the spec's scenario set (limits, bounds)",
        description=(
            "Run the gains of a gains file over the scenario set of a specification: the "
            "nominal plant, the corners of [spec.uncertainty] (lightest and heaviest plant, "
            "payload extremes) and its Monte Carlo population, each with a fresh noise seed, "
            "over [spec.validation] horizon_factor x the spec's duration, with the actuator "
            "effects of [spec.actuator] (delay, saturation, encoder quantization, velocity by "
            "difference) and the friction of [spec.friction]. Every run is judged against the "
            "spec's torque and torque-rate limits (commanded torque) and against the "
            "certificate's sound ||x||_inf bounds for inertia bounds containing every plant of "
            "the set. Reports the worst run of ||x||_inf, torque and torque rate with its "
            "scenario as a replayable spec, quantiles, and a bound on the probability of "
            "breaking a limit at the spec's confidence. Runs are mapped over CasADi threads, or "
            "on a Dask cluster with --scheduler. A progress bar goes to stderr. --out DIR "
            "writes histograms (hist_x_inf.png, hist_torque.png, hist_torque_rate.png) with the "
            "limits drawn in, runs.csv, robustness.json and the worst scenarios' specs "
            "(worst_<quantity>.spec.json, readable by every command that takes a spec). Exit "
            "code 3 when a limit is broken in any run."
        ),
    )
    p.add_argument("spec", metavar="SPEC.toml", help="the specification (TOML or JSON)")
    p.add_argument("--gains", required=True, metavar="GAINS",
                   help="the gains: a gains file (gains.json or gains.yaml of elgain design "
                        "--out), design.json, or numbers KP,KI,ALPHA0,ALPHA1")
    p.add_argument("--runs", metavar="N",
                   help="number of runs (default [spec.validation] runs, or one per plant)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="Dask scheduler address (tcp://host:8786): run the chunks there")
    p.add_argument("--threads", default="2", metavar="K",
                   help="CasADi threads per chunk without --scheduler (default 2)")
    p.add_argument("--out", metavar="DIR",
                   help="write the histograms, runs.csv, robustness.json and replay specs here")
    p.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    add_json_flag(p)
    p.set_defaults(run=run)


class ProgressBar:
    """A text progress bar on stderr: redrawn in place on a terminal, a few lines otherwise."""

    def __init__(self, label: str, quiet: bool = False, width: int = 30):
        self.label, self.quiet, self.width = label, quiet, width
        self.t0 = time.perf_counter()
        self.tty = sys.stderr.isatty()
        self.last = -1

    def __call__(self, done: int, total: int) -> None:
        if self.quiet:
            return
        frac = done / total if total else 1.0
        step = int(frac * 10)
        if not self.tty and step == self.last and done < total:
            return  # one line per tenth when stderr is a file or a pipe
        self.last = step
        filled = int(frac * self.width)
        bar = "#" * filled + "." * (self.width - filled)
        line = (f"{self.label} [{bar}] {done}/{total} runs "
                f"({time.perf_counter() - self.t0:.1f} s)")
        end = "\n" if (not self.tty or done >= total) else ""
        print(("\r" if self.tty else "") + line, end=end, file=sys.stderr, flush=True)


def _client(address: str) -> Any:
    try:
        from distributed import Client
    except ImportError:  # pragma: no cover - dask is an optional extra
        raise ValidationError("--scheduler", "the dask extra installed (pip install "
                              "'elgain_opt[dask]')", address) from None
    try:
        return Client(address, timeout=30)
    except (OSError, TimeoutError) as exc:
        raise ValidationError("--scheduler", "the address of a running Dask scheduler",
                              address, hint=str(exc)) from None


def run(args: argparse.Namespace) -> Output:
    from ..design.scenarios import ScenarioSet  # the stages load when the command runs
    from ..design.spec import PerformanceSpec

    runs = None if args.runs is None else whole(args.runs, "--runs", 1)
    threads = whole(args.threads, "--threads", 1)
    out_dir = output_directory(args.out)
    spec = PerformanceSpec.from_toml(args.spec)
    sset = ScenarioSet.from_spec(spec, runs=runs)
    # any form of gains (gains.json/yaml, design.json, numbers), checked as every stage does
    gains = as_gains(args.gains, n=sset.model.n, field="--gains")
    bar = ProgressBar("robustness", quiet=args.quiet)
    client = _client(args.scheduler) if args.scheduler else None
    try:
        result = sset.run(gains, executor=client, threads=threads, progress=bar)
    finally:
        if client is not None:
            client.close()
    data = result.to_dict()
    data["settings"] = {"spec": str(args.spec), "gains": str(args.gains),
                        "scheduler": args.scheduler, "threads": threads}
    text = _summary(result)
    if out_dir is not None:
        files = _write(result, data, out_dir)
        data["files"] = files
        text += "\n  wrote: " + ", ".join(files)
    broken = [b["limit"] for b in data["broken"]]
    return Output(data=data, text=text, exit_code=3 if not result.all_limits_met else 0,
                  message="" if result.all_limits_met else (
                      f"limits broken in {result.runs - int(result.run_met.sum())} of "
                      f"{result.runs} runs: " + (", ".join(broken) or "the loop diverged")))


def _summary(result: Any) -> str:
    s = result.scenario_set
    d = result.to_dict()
    lines = [f"robustness of {s.spec.name} on {s.plant.model.name}: {result.runs} runs of "
             f"{s.duration:g} s ({', '.join(f'{v} {k}' for k, v in d['scenarios'].items() if v)}"
             f"), {s.effects.describe()}"]
    for q, unit in (("x_inf", ""), ("torque", " N m"), ("torque_rate", " N m per period")):
        w = result.worst(q)
        where = f" joint {w.joint + 1}" if w.joint is not None else ""
        lim = f" of limit {w.limit:g} ({w.ratio:.3g}x)" if w.limit is not None else ""
        lines.append(f"  worst {q:11s} {w.value:.4g}{unit}{where}{lim}  in scenario "
                     f"'{w.scenario.name}' (noise seed {w.scenario.noise_seed})")
    lines.append(f"  limits met in {int(result.run_met.sum())}/{result.runs} runs"
                 + ("" if result.all_limits_met else
                    " -- broken: " + ", ".join(f"{b['limit']} ({b['runs']} runs)"
                                               for b in d["broken"])))
    fp = d["failure_probability"]
    lines.append(f"  P(a run breaks a limit) <= {fp['bound']:.3g} at confidence "
                 f"{fp['confidence']:g} (Clopper-Pearson over these runs)")
    if result.fraction_bounds_held is not None:
        ib = result.inertia
        lines.append(f"  sound ||x||_inf bounds held in {result.fraction_bounds_held:.1%} of runs"
                     f" (inertia bounds [{ib.lo:.4g}, {ib.hi:.4g}] over the set, "
                     f"{'certified' if ib.certified else 'NOT certified'})")
    lines.append(f"  {result.elapsed:.2f} s")
    return "\n".join(lines)


def _write(result: Any, data: dict, out: Path) -> list[str]:
    from ..outputs.plots import robustness_figures

    files = [str(f) for f in robustness_figures(result, out)]
    rows = result.rows()
    try:
        with open(out / "runs.csv", "w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        files.append(str(out / "runs.csv"))
        for q in ("x_inf", "torque", "torque_rate"):
            path = out / f"worst_{q}.spec.json"
            path.write_text(json.dumps(jsonable(result.worst(q).scenario.to_spec()), indent=2)
                            + "\n", encoding="utf-8")
            files.append(str(path))
        path = out / "robustness.json"
        path.write_text(json.dumps(jsonable(data), indent=2) + "\n", encoding="utf-8")
        files.append(str(path))
    except OSError as exc:
        raise ValidationError("--out", "a writable directory", str(out),
                              hint=exc.strerror) from None
    return files
