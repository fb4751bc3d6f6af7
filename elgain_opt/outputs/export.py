"""Gains files: the designed law in JSON and YAML, ready for a joint controller's parameters.

The model-free PID (4.1)-(4.2), tau = alpha (K_I eps + K_P e + edot) with eps' = e and
e = q_d - q, is per joint the ordinary parallel PID

    tau_i = p_i e_i + i_i eps_i + d_i edot_i,    p = alpha K_P,  i = alpha K_I,  d = alpha,

which is what joint controllers (e.g. a ros2_control PID's ``p``, ``i``, ``d`` per joint) take.
The files carry both forms, the controller period, the limits the gains were designed for and
the certificate's and validation run's headline numbers, so a reviewer can trace them.

Layout (JSON and YAML alike)::

    controller: "model-free PID (4.1)-(4.2) ..."
    law: "tau_i = p_i e_i + i_i eps_i + d_i edot_i, ..."
    period_s: 0.001
    joints:
      q1: {p: ..., i: ..., d: ..., torque_limit: ..., torque_rate_limit: ...}
      ...
    paper_form: {kp: [...], ki: [...], alpha0: ..., alpha1: ..., alpha: ...}
    provenance: {model, objective, elgain_opt version, certificate, validation}

:func:`elgain_opt.gains.as_gains` reads either file back into
:class:`~elgain_opt.gains.PIDGains` (from the paper form, checked against the standard form), as
do ``elgain codegen --gains FILE`` and every stage that takes gains.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from .._version import __version__
from ..errors import ValidationError
from ..gains import PIDGains

__all__ = ["gains_document", "write_gains"]

LAW = ("tau_i = p_i e_i + i_i eps_i + d_i edot_i, eps_i' = e_i, e = q_d - q, edot = qd_d - qd "
       "(parallel PID; eps the integral of the position error)")
CONTROLLER = ("model-free PID (4.1)-(4.2): tau = alpha (K_I eps + K_P e + edot), "
              "p = alpha K_P, i = alpha K_I, d = alpha")


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(float(x)) else None


def gains_document(design: Any) -> dict[str, Any]:
    """The gains file's content for a :class:`~elgain_opt.design.gain_design.GainDesign`."""
    g: PIDGains = design.gains
    p = design.problem
    std = g.standard_pid()
    names = [str(s) for s in p.model.q]
    joints = {}
    for i, name in enumerate(names):
        joints[name] = {"p": float(std.p[i]), "i": float(std.i[i]), "d": float(std.d[i]),
                        "torque_limit": _finite(p.torque_limit[i]),
                        "torque_rate_limit": _finite(p.rate_limit[i])}
    cert = design.certificate
    val = design.validation
    return {
        "status": design.status,
        "controller": CONTROLLER,
        "law": LAW,
        "period_s": float(p.spec.period),
        "units": {"p": "N m / rad", "i": "N m / (rad s)", "d": "N m s / rad",
                  "torque_limit": "N m", "torque_rate_limit": "N m per period"},
        "joints": joints,
        "paper_form": {"kp": g.kp.tolist(), "ki": g.ki.tolist(), "alpha0": g.alpha0,
                       "alpha1": g.alpha1, "alpha": g.alpha},
        "provenance": {
            "elgain_opt": __version__,
            "model": p.model.name,
            "spec": p.spec.source or p.spec.name,
            "objective": design.objective,
            "certificate": {"lambda_min_T": cert.lambda_min_T,
                            "paper_measure": cert.paper_measure, "iss": bool(cert.iss),
                            "exact_verified": bool(cert.exact_verified)},
            "validation": {"seed": int(val["seed"]), "x_inf": val["x_inf"],
                           "tau_inf": val["tau_inf"], "dtau_inf": val["dtau_inf"],
                           "all_limits_met": bool(val["all_limits_met"]),
                           "targets_met": bool(design.targets_met)},
        },
    }


def write_gains(design: Any, out_dir: str | Path) -> list[Path]:
    """Write ``gains.json`` and ``gains.yaml`` into ``out_dir`` (created); return the paths."""
    doc = gains_document(design)
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        pj = out / "gains.json"
        pj.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
        import yaml  # only here: its import is ~50 ms of a warm `elgain design --out`

        py = out / "gains.yaml"
        py.write_text("# elgain_opt gains file: per-joint p, i, d under 'joints' (see 'law')\n"
                      + yaml.safe_dump(doc, sort_keys=False),
                      encoding="utf-8")
    except OSError as exc:
        raise ValidationError("--out", "a writable directory", str(out),
                              hint=exc.strerror) from None
    return [pj, py]
