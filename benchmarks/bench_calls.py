"""One-state calls from Python: the compiled numeric model against Pinocchio's Python binding.

For the paper's 2-DOF arm and the 7-link planar arm of bench_dynamics (the same robots, the same
Pinocchio models built programmatically), each quantity is called from Python for one state,
with its inputs validated, and timed beside the same quantity from Pinocchio's binding:

=====================  =========================================  ===============================
quantity               ours (``model.numeric().compiled()``)      Pinocchio (Python)
=====================  =========================================  ===============================
M(q)                   ``M(q)``                                   ``crba`` (upper triangle)
C(q, qd)               ``C(q, qd)``                               ``computeCoriolisMatrix``
g(q)                   ``g(q)``                                   ``computeGeneralizedGravity``
forward dynamics       ``forward_dynamics(q, qd, tau)``           ``aba``
inverse dynamics       ``inverse_dynamics(q, qd, qdd)``           ``rnea``
controller step        ``pid_step(q, qd, q_d, qd_d, eps, g, dt)`` ``aba`` (no controller there)
=====================  =========================================  ===============================

The compiled model answers such calls through its generated CPython extension
(:mod:`elgain_opt.numeric.native`): the arrays are read in place, checked (length, finite
entries) and a new array is returned. The uncompiled model (CasADi's virtual machine through
``Function.buffer``) and a plain CasADi call are listed too. Target (issue 15): every compiled
one-state call at most as slow as the binding's call of the same quantity (ratio <= 1).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _table import markdown
from _timing import per_call
from bench_dynamics import ARM7, PAPER_ARM, _arm_params, _pinocchio_python_model

from elgain_opt.gains import PIDGains
from elgain_opt.model.robots import paper_2dof, planar_arm
from elgain_opt.numeric.cache import find_compiler

CALLS = 20_000


def _fmt(t: float) -> str:
    return f"{t * 1e9:.0f} ns" if t < 1e-6 else f"{t * 1e6:.2f} us"


def _bench(label: str, model, spec: dict, rows: list, notes: list) -> None:
    import pinocchio as pin

    n = model.n
    nm = model.numeric()
    cm = nm.compiled()
    pmodel = _pinocchio_python_model(_arm_params(spec))
    pdata = pmodel.createData()
    rng = np.random.default_rng(3)
    q, qd, tau, qdd, eps, q_d, qd_d = (rng.normal(size=n) for _ in range(7))
    gains = PIDGains(np.full(n, 15.0), np.full(n, 15.0), 2.0, 32.0)
    ours = {
        "M(q)": (lambda: cm.M(q), lambda: pin.crba(pmodel, pdata, q), "crba"),
        "C(q, qd)": (lambda: cm.C(q, qd), lambda: pin.computeCoriolisMatrix(pmodel, pdata, q, qd),
                     "computeCoriolisMatrix"),
        "g(q)": (lambda: cm.g(q), lambda: pin.computeGeneralizedGravity(pmodel, pdata, q),
                 "computeGeneralizedGravity"),
        "forward dynamics": (lambda: cm.forward_dynamics(q, qd, tau),
                             lambda: pin.aba(pmodel, pdata, q, qd, tau), "aba"),
        "inverse dynamics": (lambda: cm.inverse_dynamics(q, qd, qdd),
                             lambda: pin.rnea(pmodel, pdata, q, qd, qdd), "rnea"),
        "controller step": (lambda: cm.pid_step(q, qd, q_d, qd_d, eps, gains, 1e-3),
                            lambda: pin.aba(pmodel, pdata, q, qd, tau), "aba"),
    }
    worst = 0.0
    for what, (mine, theirs, name) in ours.items():
        t_ours, t_pin = per_call(mine, CALLS), per_call(theirs, CALLS)
        worst = max(worst, t_ours / t_pin)
        rows.append([label, what, "compiled(), one state, validated", _fmt(t_ours),
                     f"Pinocchio {name}: {_fmt(t_pin)}", f"{t_ours / t_pin:.2f}"])
    t_vm = per_call(lambda: nm.forward_dynamics(q, qd, tau), 3000)
    t_ca = per_call(lambda: nm.fn.forward_dynamics(q, qd, tau, np.zeros(n)), 3000)
    t_pin = per_call(lambda: pin.aba(pmodel, pdata, q, qd, tau), CALLS)
    rows.append([label, "forward dynamics", "uncompiled (CasADi VM, Function.buffer), one state, "
                 "validated", _fmt(t_vm), f"Pinocchio aba: {_fmt(t_pin)}", f"{t_vm / t_pin:.2f}"])
    rows.append([label, "forward dynamics", "CasADi Function called from Python (no validation)",
                 _fmt(t_ca), f"Pinocchio aba: {_fmt(t_pin)}", f"{t_ca / t_pin:.2f}"])
    # the same numbers as Pinocchio (its model is the physical arm: paper_2dof's printed g
    # coefficient 11.77 rounds m2 c2 g = 11.772, see bench_dynamics)
    phys = planar_arm(spec["masses"], spec["lengths"], com=spec.get("com"),
                      inertias=spec.get("inertias"),
                      rotor_inertias=spec.get("rotor_inertias")).numeric().compiled()
    fd = phys.forward_dynamics(q, qd, tau)
    ref = pin.aba(pmodel, pdata, q, qd, tau)
    notes.append(f"{label}: slowest compiled call / Pinocchio's call of the same quantity = "
                 f"{worst:.2f} (target <= 1: {'met' if worst <= 1 else 'NOT met'}); forward "
                 f"dynamics of the physical arm vs Pinocchio: max rel. diff "
                 f"{np.max(np.abs(fd - ref)) / np.max(np.abs(ref)):.1e}.")


def run() -> dict:
    """Time one-state calls of both arms against Pinocchio's binding."""
    rows: list[list] = []
    notes: list[str] = []
    if find_compiler() is None:
        notes.append("no C compiler: nothing to compare")
    else:
        try:
            import pinocchio  # noqa: F401
        except ImportError:
            notes.append("pinocchio (pin) not installed: no baseline")
        else:
            arm7 = planar_arm(ARM7["masses"], ARM7["lengths"],
                              rotor_inertias=ARM7["rotor_inertias"], name="planar_7link")
            for label, model, spec in (("paper_2dof", paper_2dof(), PAPER_ARM),
                                       ("planar_7link", arm7, ARM7)):
                _bench(label, model, spec, rows, notes)
    notes.append(f"Per call: best of 3 repeats of {CALLS} calls (uncompiled and plain CasADi: "
                 "3000). One random state; inputs are float64 numpy vectors (lists and other "
                 "inputs take the general, validating path). The controller step has no "
                 "Pinocchio counterpart: it is set beside aba, the binding's dynamics call.")
    return {"title": "One-state calls from Python: compiled model vs Pinocchio's binding",
            "columns": ["model", "quantity", "ours", "time per call", "baseline (same run)",
                        "ours / baseline"],
            "rows": rows, "notes": "\n".join(notes)}


if __name__ == "__main__":
    print(markdown(run()))
