"""C code generation for embedding: the dynamics and the sampled PID controller.

:func:`generate_c` writes, for a model named ``arm`` (the prefix is the model name made a C
identifier):

* ``arm_casadi.c`` / ``arm_casadi.h`` -- CasADi's generated code for the functions of
  :mod:`elgain_opt.numeric.functions` (the raw CasADi calling convention: argument/result pointer
  arrays and caller-supplied work arrays);
* ``arm.h`` / ``arm.c`` -- the documented API: one plain C function per quantity,
  ``int arm_forward_dynamics(const double q[N], ..., double qdd[N])``, whose work arrays are
  fixed-size locals sized at generation time. ``arm.c`` includes ``arm_casadi.c`` with
  CasADi's symbols made ``static inline`` (its internal helpers renamed), so it is the one file
  to compile and the compiler inlines CasADi's code into the documented functions; the joint
  angles are handed on as a local copy, which lets the compiler drop CasADi's per-read NULL
  tests and fuse each angle's sin and cos into one ``sincos`` call (with one reciprocal per
  pivot in the solve, the 2-DOF forward dynamics went from 29 to about 24 ns at ``-O2``, see
  ``benchmarks/bench_dynamics.py``). Linking ``arm_casadi.c`` as well, for CasADi's calling
  convention, defines no symbol twice;
* ``example_main.c`` and a ``Makefile``; the build line is in the header and in the result.

No generated code path allocates memory: CasADi is run with ``with_mem`` off (its memory API is
the only place that would allocate), the work arrays live on the stack with sizes known at
compile time, and the sources are checked for ``malloc``/``calloc``/``realloc``/``free``.
Everything compiles with ``gcc -std=c99 -Wall -Wextra -Werror -O2``.

:func:`verify_c` compiles the sources (when a compiler is present), runs the example, loads the
library back with :mod:`ctypes` and compares every function with the SymPy model evaluated in
40-digit arithmetic (mpmath) at random states: the error of an output is
``||c - ref||_inf / ||ref||_inf`` (``||c||_inf`` where ref is exactly zero), and it must stay
below 1e-12.
"""

from __future__ import annotations

import ctypes
import os
import re
import subprocess
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import casadi as ca
import mpmath
import numpy as np
import sympy as sp

from ..errors import ValidationError
from ..gains import PIDGains, as_gains
from ..model.chain import reference_terms
from .cache import CompilerError, compiled_library, find_compiler
from .csource import static_helpers
from .functions import NumericModel, numeric_model

if TYPE_CHECKING:  # pragma: no cover
    from ..model.euler_lagrange import EulerLagrangeModel

__all__ = [
    "CFLAGS",
    "CodegenResult",
    "GeneratedFunction",
    "codegen",
    "generate_c",
    "verify_c",
]

CFLAGS: tuple[str, ...] = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-O2")
TOLERANCE = 1e-12
_ALLOCATORS = re.compile(r"\b(malloc|calloc|realloc|free)\s*\(")

_DOCS = {
    "M": "Inertia matrix M(q) of (3.1), column-major: M[i + N*j] = M_ij.",
    "C": "Coriolis/centrifugal matrix C(q, qd) of (3.1), column-major: C[i + N*j] = C_ij.",
    "g": "Gravity vector g(q) of (3.1).",
    "forward_dynamics": "Forward dynamics of (3.1): qdd solves M(q) qdd = tau + d - C(q, qd) qd"
                        " - g(q)\n * (LDL^T factorisation of M, no inverse formed).",
    "inverse_dynamics": "Inverse dynamics of (3.1) with d = 0: tau = M(q) qdd + C(q, qd) qd + "
                        "g(q).",
    "closed_loop": "Right-hand side of the closed loop under the continuous model-free PID "
                   "(4.1)-(4.2):\n * x = (q, qd, eps) (3N), e = q_d - q, edot = qd_d - qd,\n"
                   " * tau = alpha (diag(ki) eps + diag(kp) e + edot),\n"
                   " * xdot = (qd, qdd(q, qd, tau, d), e). Also returns tau.",
    "pid_step": "One period of the sampled model-free PID (4.1)-(4.2):\n"
                " * e = q_d - q, edot = qd_d - qd (qd measured),\n"
                " * tau = alpha (diag(ki) eps + diag(kp) e + edot),\n"
                " * eps_next = eps + dt e (forward Euler for eps' = e; tau uses eps before the "
                "update).",
}
_ARG_DOCS = {
    "q": "joint positions [rad or m]", "qd": "joint velocities", "qdd": "joint accelerations",
    "tau": "joint torques/forces", "d": "disturbance torques (zeros if none)",
    "x": "state (q, qd, eps)", "q_d": "reference positions", "qd_d": "reference velocities",
    "kp": "diagonal of K_P", "ki": "diagonal of K_I", "alpha": "scalar gain alpha",
    "eps": "integrator state (integral of e)", "dt": "controller period [s]",
    "p": "physical parameters (see the header's parameter list)",
    "M": "inertia matrix (column-major)", "C": "Coriolis matrix (column-major)",
    "g": "gravity torques", "xdot": "state derivative", "eps_next": "next integrator state",
}


@dataclass(frozen=True)
class GeneratedFunction:
    """One function of the generated C API."""

    name: str
    c_name: str
    casadi_name: str
    inputs: tuple[tuple[str, int], ...]
    outputs: tuple[tuple[str, int], ...]
    doc: str

    def signature(self) -> str:
        parts = []
        for nm, size in self.inputs:
            parts.append(f"double {nm}" if size == 1 and nm in ("alpha", "dt")
                         else f"const double {nm}[{size}]")
        parts += [f"double {nm}[{size}]" for nm, size in self.outputs]
        return f"int {self.c_name}({', '.join(parts)})"

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "c_name": self.c_name, "signature": self.signature(),
                "inputs": [{"name": a, "size": s} for a, s in self.inputs],
                "outputs": [{"name": a, "size": s} for a, s in self.outputs]}


@dataclass
class CodegenResult:
    """What :func:`generate_c` wrote and what :func:`verify_c` found.

    Attributes
    ----------
    out_dir : pathlib.Path
    prefix : str
        C prefix of every public symbol.
    files : list of str
        File names written in ``out_dir``.
    functions : list of GeneratedFunction
    build_command : str
        The compile line of the example (run in ``out_dir``).
    gains : PIDGains or None
        Baked-in controller gains, or None when kp, ki and alpha are inputs.
    dt : float or None
        Baked-in controller period, or None when it is an input.
    compiled, example_ran : bool
        Whether the sources compiled with :data:`CFLAGS` and the example ran (exit 0).
    example_output : str
    max_error : float or None
        Largest relative error over all functions and test states (None if not verified).
    errors : dict
        Function name -> its largest relative error.
    verified_against : str
        ``"compiled C vs SymPy (mpmath, 40 digits)"``, or the CasADi SX functions when no
        compiler is present.
    notes : list of str
    """

    out_dir: Path
    prefix: str
    files: list[str]
    functions: list[GeneratedFunction]
    build_command: str
    gains: PIDGains | None = None
    dt: float | None = None
    parametric: bool = False
    compiled: bool = False
    example_ran: bool = False
    example_output: str = ""
    max_error: float | None = None
    errors: dict[str, float] = field(default_factory=dict)
    verified_against: str = ""
    tolerance: float = TOLERANCE
    states_checked: int = 0
    notes: list[str] = field(default_factory=list)

    @property
    def verified(self) -> bool:
        return self.max_error is not None and self.max_error <= self.tolerance

    def to_dict(self) -> dict[str, Any]:
        return {
            "out_dir": str(self.out_dir), "prefix": self.prefix, "files": list(self.files),
            "functions": [f.to_dict() for f in self.functions],
            "build_command": self.build_command, "compiled": self.compiled,
            "example_ran": self.example_ran, "example_output": self.example_output,
            "max_error": self.max_error, "errors": dict(self.errors),
            "tolerance": self.tolerance, "verified": self.verified,
            "verified_against": self.verified_against, "states_checked": self.states_checked,
            "gains": None if self.gains is None else self.gains.to_dict(),
            "dt": self.dt, "parametric": self.parametric, "notes": list(self.notes),
        }


# --------------------------------------------------------------------------------------------
# Generation
# --------------------------------------------------------------------------------------------
def c_prefix(name: str) -> str:
    """A C identifier made from a model name (``planar-7link`` -> ``planar_7link``)."""
    s = re.sub(r"\W", "_", name.strip()) or "model"
    return s if not s[0].isdigit() else f"m_{s}"


def _renamed(f: ca.Function, name: str) -> ca.Function:
    if not f.is_a("SXFunction"):  # the loops of long chains (chain_loops): one call of f
        ins = f.mx_in()
        return ca.Function(name, ins, f.call(ins), f.name_in(), f.name_out())
    ins = f.sx_in()
    return ca.Function(name, ins, f.call(ins), f.name_in(), f.name_out(), {"cse": True})


def _silence_unused_parameters(source: str) -> str:
    """Insert ``(void)x;`` for unused parameters of CasADi's functions (``-Wextra`` clean)."""
    lines = source.split("\n")
    out: list[str] = []
    i = 0
    head = re.compile(r"^(?:static |CASADI_SYMBOL_EXPORT )*[\w\s\*]+?\b\w+\((.*)\)\s*\{\s*$")
    while i < len(lines):
        line = lines[i]
        m = head.match(line)
        if not m or line.startswith((" ", "\t", "#")) or "=" in line:
            out.append(line)
            i += 1
            continue
        j = i + 1
        while j < len(lines) and lines[j] != "}":
            j += 1
        body = "\n".join(lines[i + 1:j])
        params = []
        for decl in m.group(1).split(","):
            decl = decl.strip()
            if not decl or decl == "void":
                continue
            pname = re.findall(r"(\w+)\s*(?:\[\s*\w*\s*\])?$", decl)
            if pname:
                params.append(pname[0])
        out.append(line)
        for pn in params:
            if not re.search(rf"\b{re.escape(pn)}\b", body):
                out.append(f"  (void){pn};")
        out.extend(lines[i + 1:j + 1])
        i = j + 1
    return "\n".join(out)


def _numbers(values: Any) -> str:
    """Shortest round-trip decimals, comma separated (``repr`` of a numpy scalar would print
    ``np.float64(15.0)`` into the C sources)."""
    return ", ".join(repr(float(v)) for v in values)


def _header(prefix: str, nm: NumericModel, funcs: list[GeneratedFunction], build: str,
            gains, dt) -> str:
    n = nm.n
    P = prefix.upper()
    guard = f"{P}_H"
    lines = [
        f"/* {prefix}.h -- generated by elgain_opt from the model '{nm.model.name}'.",
        " *",
        f" * Dynamics M(q) qdd + C(q, qd) qd + g(q) = tau + d  (3.1), N = {n} joints, and the",
        " * model-free PID (4.1)-(4.2) as a sampled controller step.",
        " *",
        " * Conventions: arrays of doubles, vectors of length N, matrices column-major;",
        " * output arrays must not overlap input arrays; every function returns 0 on",
        " * success. No function allocates memory: work arrays",
        " * are fixed-size locals (sizes known at generation time), so the calls are",
        " * reentrant and safe in real-time loops.",
        " *",
        f" * Build (C99): {build}",
    ]
    if gains is not None:
        lines += [" *", " * Controller gains baked in:",
                  f" *   kp = [{_numbers(gains[0])}]", f" *   ki = [{_numbers(gains[1])}]",
                  f" *   alpha = {_numbers([gains[2]])}"]
    if dt is not None:
        lines += [f" * Controller period baked in: dt = {_numbers([dt])} s"]
    if nm.parametric:
        lines += [" *", f" * Parameter vector p ({len(nm.parameter_names)} entries, in order):"]
        lines += [f" *   p[{i}] = {name} (model value {_numbers([v])})"
                  for i, (name, v) in enumerate(zip(nm.parameter_names, nm.p0, strict=True))]
    lines += [" */", f"#ifndef {guard}", f"#define {guard}", "",
              "#ifdef __cplusplus", 'extern "C" {', "#endif", "",
              f"/** Number of joints. */\n#define {P}_N {n}"]
    if nm.parametric:
        lines.append(f"/** Number of physical parameters (length of p). */\n"
                     f"#define {P}_NP {len(nm.parameter_names)}")
    lines.append("")
    for f in funcs:
        doc = [f"/** {_DOCS[f.name]}", " *"]
        for a, s in f.inputs:
            doc.append(f" * @param {a} [{s}] in: {_ARG_DOCS.get(a, '')}")
        for a, s in f.outputs:
            doc.append(f" * @param {a} [{s}] out: {_ARG_DOCS.get(a, '')}")
        doc.append(" * @return 0 on success.")
        doc.append(" */")
        lines += [*doc, f.signature() + ";", ""]
    lines += ["#ifdef __cplusplus", "}", "#endif", f"#endif /* {guard} */", ""]
    return "\n".join(lines)


#: Inputs that carry joint angles; the documented functions pass them to CasADi's code as
#: local copies (see :func:`_wrappers`).
_ANGLE_INPUTS = ("q", "x")


def _wrappers(prefix: str, funcs: list[GeneratedFunction],
              sizes: dict[str, tuple[int, int, int, int]]) -> str:
    cg_name = f"{prefix}_casadi"
    lines = [
        f"/* {prefix}.c -- the documented API of {prefix}.h.",
        " *",
        f" * This file includes CasADi's generated {cg_name}.c with every CasADi symbol made",
        " * static (its internal ones renamed), so it compiles on its own and the compiler can",
        " * inline CasADi's code into each function below. The joint angles (q, or x for the",
        " * closed loop) are passed on as a local copy: CasADi's code tests each argument",
        " * pointer for NULL before every read, and on a local array those tests fold away, so",
        " * the compiler sees one value per angle and computes its sin and cos in one sincos",
        f" * call. Linking the separately compiled {cg_name}.c as well (for CasADi's own",
        " * calling convention) is fine: no symbol is defined twice. Work arrays are",
        " * fixed-size locals: no allocation. */",
        f'#include "{prefix}.h"',
        "#undef CASADI_SYMBOL_EXPORT",
        "#define CASADI_SYMBOL_EXPORT static inline",
        "#define CASADI_CODEGEN_PREFIX",
        f"#define CODEGEN_PREFIX {prefix}_api_",
        f'#include "{cg_name}.c"',
        "",
    ]
    for f in funcs:
        n_arg, n_res, n_iw, n_w = (max(v, 1) for v in sizes[f.name])
        lines.append(f.signature() + " {")
        lines.append(f"  const casadi_real* arg[{n_arg}];")
        lines.append(f"  casadi_real* res[{n_res}];")
        lines.append(f"  casadi_int iw[{n_iw}];")
        lines.append(f"  casadi_real w[{n_w}];")
        copied = [(a, s) for a, s in f.inputs if a in _ANGLE_INPUTS]
        if copied:
            lines.append(f"  double {', '.join(f'in_{a}[{s}]' for a, s in copied)};")
            # element by element: a copy loop is vectorised at -O2, and its 16-byte loads of
            # arrays the caller wrote 8 bytes at a time stall on store forwarding
            for a, s in copied:
                lines += [f"  in_{a}[{i}] = {a}[{i}];" for i in range(s)]
        for k, (a, s) in enumerate(f.inputs):
            if a in _ANGLE_INPUTS:
                lines.append(f"  arg[{k}] = in_{a};")
            elif s == 1 and a in ("alpha", "dt"):
                lines.append(f"  arg[{k}] = &{a};")
            else:
                lines.append(f"  arg[{k}] = {a};")
        for k, (a, _) in enumerate(f.outputs):
            lines.append(f"  res[{k}] = {a};")
        lines.append(f"  return {f.casadi_name}(arg, res, iw, w, 0);")
        lines.append("}")
        lines.append("")
    return "\n".join(lines)


def _example(prefix: str, nm: NumericModel, funcs: dict[str, GeneratedFunction], gains,
             dt) -> str:
    P = prefix.upper()
    pid = funcs["pid_step"]
    has = {a for a, _ in pid.inputs}
    par = ", p" if nm.parametric else ""
    lines = [
        f"/* example_main.c -- evaluates the generated {prefix} functions once and runs a few",
        " * controller periods; prints the results and exits 0 if every number is finite. */",
        "#include <math.h>", "#include <stdio.h>", f'#include "{prefix}.h"', "",
        "static int finite_all(const double *v, int len) {",
        "  int i;",
        "  for (i = 0; i < len; ++i) if (!isfinite(v[i])) return 0;",
        "  return 1;",
        "}", "",
        "int main(void) {",
        f"  double q[{P}_N], qd[{P}_N], tau[{P}_N], d[{P}_N], qdd[{P}_N], tau_id[{P}_N];",
        f"  double q_d[{P}_N], qd_d[{P}_N], eps[{P}_N], eps_next[{P}_N], u[{P}_N];",
        f"  double M[{P}_N * {P}_N];",
    ]
    if nm.parametric:
        vals = ", ".join(repr(float(v)) for v in nm.p0)
        lines.append(f"  const double p[{P}_NP] = {{{vals}}};")
    if "kp" in has:
        lines.append(f"  double kp[{P}_N], ki[{P}_N];")
        lines.append("  const double alpha = 34.0; /* example gains: kp = ki = 15, alpha = 34 */")
    if "dt" in has:
        lines.append("  const double dt = 0.001; /* example controller period [s] */")
    lines += [
        "  int i, k, ok = 1;",
        f"  for (i = 0; i < {P}_N; ++i) {{",
        "    q[i] = 0.1 * (i + 1); qd[i] = -0.2 * (i + 1); tau[i] = 1.0; d[i] = 0.0;",
        "    q_d[i] = 0.5; qd_d[i] = 0.0; eps[i] = 0.0;",
    ]
    if "kp" in has:
        lines.append("    kp[i] = 15.0; ki[i] = 15.0;")
    lines += [
        "  }",
        f"  ok &= {prefix}_M(q{par}, M) == 0 && finite_all(M, {P}_N * {P}_N);",
        f"  ok &= {prefix}_forward_dynamics(q, qd, tau, d{par}, qdd) == 0;",
        f"  ok &= {prefix}_inverse_dynamics(q, qd, qdd{par}, tau_id) == 0;",
        '  printf("forward dynamics qdd =");',
        f'  for (i = 0; i < {P}_N; ++i) printf(" %.12g", qdd[i]);',
        '  printf("\\ninverse dynamics of it, tau =");',
        f'  for (i = 0; i < {P}_N; ++i) printf(" %.12g", tau_id[i]);',
        '  printf("\\n");',
        f"  ok &= finite_all(qdd, {P}_N) && finite_all(tau_id, {P}_N);",
        "  for (k = 0; k < 3; ++k) {",
    ]
    call_args = ["q", "qd", "q_d", "qd_d", "eps"]
    if "kp" in has:
        call_args += ["kp", "ki", "alpha"]
    if "dt" in has:
        call_args.append("dt")
    lines += [
        f"    ok &= {prefix}_pid_step({', '.join(call_args)}, u, eps_next) == 0;",
        '    printf("controller step %d: tau =", k);',
        f'    for (i = 0; i < {P}_N; ++i) printf(" %.12g", u[i]);',
        '    printf("\\n");',
        f"    ok &= finite_all(u, {P}_N) && finite_all(eps_next, {P}_N);",
        f"    for (i = 0; i < {P}_N; ++i) eps[i] = eps_next[i];",
        "  }",
        '  printf(ok ? "ok\\n" : "FAILED\\n");',
        "  return ok ? 0 : 1;",
        "}", "",
    ]
    return "\n".join(lines)


def generate_c(model: EulerLagrangeModel | NumericModel, out_dir: str | Path, *,
               gains: Any = None, dt: float | None = None, parametric: bool = False,
               prefix: str | None = None) -> CodegenResult:
    """Write C99 sources for the model's dynamics and the sampled PID into ``out_dir``.

    Parameters
    ----------
    model : EulerLagrangeModel or NumericModel
    out_dir : path
        Created if missing.
    gains : optional
        Controller gains baked into ``pid_step`` (any form :func:`elgain_opt.gains.as_gains`
        accepts, validated as certify validates them); None makes kp, ki, alpha inputs.
    dt : float, optional
        Controller period baked into ``pid_step``; None makes it an input.
    parametric : bool
        Generate functions taking the parameter vector ``p`` (ignored for a NumericModel,
        which carries its own choice).
    prefix : str, optional
        C symbol prefix; default the model's name made an identifier.

    Raises
    ------
    ValidationError
        If ``out_dir`` cannot be created or written, or gains/dt are invalid.
    """
    nm = model if isinstance(model, NumericModel) else numeric_model(model, parametric)
    prefix = c_prefix(prefix or nm.model.name)
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".elgain_write_test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise ValidationError("out", "a directory that can be created and written",
                              str(out_dir), hint=exc.strerror or str(exc)) from None
    pid = None if gains is None else as_gains(gains, nm.n)
    baked = None if pid is None else (pid.kp, pid.ki, pid.alpha)
    step = nm.controller_step(gains=pid, dt=dt)
    sources = {"pid_step": step, **nm.codegen_functions().as_dict()}
    order = ["M", "C", "g", "forward_dynamics", "inverse_dynamics", "closed_loop", "pid_step"]
    cg_name = f"{prefix}_casadi"
    cg = ca.CodeGenerator(f"{cg_name}.c", {"with_header": True, "with_mem": False,
                                            "verbose": False, "casadi_int": "int"})
    funcs: list[GeneratedFunction] = []
    sizes: dict[str, tuple[int, int, int, int]] = {}
    for name in order:
        f = sources[name]
        casadi_name = f"{cg_name}_{name}"
        renamed = _renamed(f, casadi_name)
        cg.add(renamed)
        sizes[name] = (renamed.sz_arg(), renamed.sz_res(), renamed.sz_iw(), renamed.sz_w())
        ins = tuple((f.name_in(i), f.numel_in(i)) for i in range(f.n_in()))
        outs = tuple((f.name_out(i), f.numel_out(i)) for i in range(f.n_out()))
        funcs.append(GeneratedFunction(name, f"{prefix}_{name}", casadi_name, ins, outs,
                                       _DOCS[name]))
    try:
        cg.generate(str(out) + os.sep)  # the only way to get CasADi's header as well
    except RuntimeError as exc:
        raise ValidationError("out", "a writable directory", str(out), hint=str(exc)) from None
    c_text = static_helpers(_silence_unused_parameters((out / f"{cg_name}.c").read_text()))
    h_text = (out / f"{cg_name}.h").read_text()
    build = f"gcc {' '.join(CFLAGS)} -o example_main example_main.c {prefix}.c -lm"
    files = {
        f"{cg_name}.c": c_text,
        f"{cg_name}.h": h_text,
        f"{prefix}.h": _header(prefix, nm, funcs, build, baked, dt),
        f"{prefix}.c": _wrappers(prefix, funcs, sizes),
        "example_main.c": _example(prefix, nm, {f.name: f for f in funcs}, baked, dt),
        "Makefile": (f"CC ?= gcc\nCFLAGS ?= {' '.join(CFLAGS)}\n\n"
                     f"example_main: example_main.c {prefix}.c {cg_name}.c {prefix}.h\n"
                     f"\t$(CC) $(CFLAGS) -o $@ example_main.c {prefix}.c -lm\n\n"
                     f"clean:\n\trm -f example_main\n"),
    }
    for fname, text in files.items():
        if fname.endswith((".c", ".h")) and _ALLOCATORS.search(text):
            raise RuntimeError(f"generated {fname} calls an allocator; codegen options wrong")
        try:
            (out / fname).write_text(text)
        except OSError as exc:
            raise ValidationError("out", "a writable directory", str(out / fname),
                                  hint=exc.strerror or str(exc)) from None
    return CodegenResult(out_dir=out, prefix=prefix, files=list(files), functions=funcs,
                         build_command=build, gains=pid,
                         dt=None if dt is None else float(dt), parametric=nm.parametric)


# --------------------------------------------------------------------------------------------
# Verification
# --------------------------------------------------------------------------------------------
class _Reference:
    """The SymPy model evaluated in 40-digit arithmetic (mpmath)."""

    DPS = 40

    def __init__(self, nm: NumericModel):
        model = nm.model
        self.n = model.n
        self.label = "SymPy (mpmath, 40 digits)"
        self._memo: dict[tuple, list] = {}
        # chains too large for SymPy (URDF) have their own independent high-precision
        # evaluation of M, C, g: the Jacobian formula, not the recursions the code comes from
        self._chain = model.chain if not nm.parametric else None
        if self._chain is not None:
            self.label = "the chain's Jacobian formula (mpmath, 40 digits)"
            return
        if nm.parametric:
            pf = model.parametric
            exprs, extra = (pf.M, pf.C, pf.g), list(pf.symbols)
        else:
            exprs, extra = (model.M, model.C, model.g), []
        args = [*model.q, *model.qd, *extra]
        self._f = [sp.lambdify(args, sp.Matrix(e), modules="mpmath") for e in exprs]

    def mats(self, q, qd, p):
        key = tuple(float(v) for v in (*q, *qd, *p))
        if key not in self._memo:  # every function of one state shares its M, C, g
            self._memo.clear()
            self._memo[key] = self._mats(q, qd, p)
        return self._memo[key]

    def _mats(self, q, qd, p):
        if self._chain is not None:
            return list(reference_terms(self._chain, q, qd, dps=self.DPS))
        with mpmath.workdps(self.DPS):
            vals = [mpmath.mpf(float(v)) for v in (*q, *qd, *p)]
            return [mpmath.matrix(f(*vals)) for f in self._f]

    def evaluate(self, name: str, inputs: dict[str, np.ndarray], p: np.ndarray):
        n = self.n
        mp = mpmath
        with mp.workdps(self.DPS):
            def vec(a):
                return mp.matrix([mp.mpf(float(v)) for v in np.ravel(a)])

            if name == "pid_step":
                q, qd, q_d, qd_d, eps = (vec(inputs[k]) for k in ("q", "qd", "q_d", "qd_d",
                                                                   "eps"))
                kp, ki = vec(inputs["kp"]), vec(inputs["ki"])
                alpha, dt = mp.mpf(float(inputs["alpha"][0])), mp.mpf(float(inputs["dt"][0]))
                e = q_d - q
                tau = [alpha * (ki[i] * eps[i] + kp[i] * e[i] + qd_d[i] - qd[i])
                       for i in range(n)]
                return [tau, [eps[i] + dt * e[i] for i in range(n)]]
            if name == "closed_loop":
                x = inputs["x"]
                q, qd, eps = x[:n], x[n:2 * n], x[2 * n:]
            else:
                q = inputs["q"]
                qd = inputs.get("qd", np.zeros(n))
            M, C, g = self.mats(q, qd, p)
            qdv = vec(qd)
            if name == "M":
                return [list(M.T)]  # column-major, as the C arrays
            if name == "C":
                return [list(C.T)]
            if name == "g":
                return [list(g)]
            bias = C * qdv + g
            if name == "inverse_dynamics":
                return [list(M * vec(inputs["qdd"]) + bias)]
            if name == "forward_dynamics":
                rhs = vec(inputs["tau"]) + vec(inputs["d"]) - bias
                return [list(mp.lu_solve(M, rhs))]
            if name == "closed_loop":
                kp, ki = vec(inputs["kp"]), vec(inputs["ki"])
                alpha = mp.mpf(float(inputs["alpha"][0]))
                e = vec(inputs["q_d"]) - vec(q)
                edot = vec(inputs["qd_d"]) - qdv
                ev = vec(eps)
                tau = mp.matrix([alpha * (ki[i] * ev[i] + kp[i] * e[i] + edot[i])
                                 for i in range(n)])
                qdd = mp.lu_solve(M, tau + vec(inputs["d"]) - bias)
                return [list(qdv) + list(qdd) + list(e), list(tau)]
        raise KeyError(name)


def _rel_error(got: np.ndarray, ref: Sequence[Any]) -> float:
    with mpmath.workdps(_Reference.DPS):
        diff = max((abs(mpmath.mpf(float(g)) - r) for g, r in zip(got, ref, strict=True)),
                   default=mpmath.mpf(0))
        scale = max((abs(r) for r in ref), default=mpmath.mpf(0))
        return float(diff / scale) if scale > 0 else float(max(abs(float(v)) for v in got))


def _state_inputs(nm: NumericModel, rng: np.random.Generator, q: np.ndarray, baked, dt
                  ) -> dict[str, np.ndarray]:
    """Values of every input name at one random state (each function takes its own); the
    functions share q and qd, so the reference's M, C, g serve all of them."""
    n = nm.n
    vals = {name: rng.normal(size=n) for name in ("qd", "tau", "d", "qdd", "q_d", "qd_d", "eps")}
    vals["q"] = q
    vals["x"] = np.concatenate([q, vals["qd"], vals["eps"]])
    vals["kp"], vals["ki"] = rng.uniform(1, 30, size=n), rng.uniform(1, 30, size=n)
    vals["alpha"] = np.array([rng.uniform(1, 40)])
    vals["dt"] = np.array([rng.uniform(1e-4, 1e-2)])
    if nm.parametric:
        vals["p"] = nm.p0 * rng.uniform(0.8, 1.2, size=nm.p0.size)
    return vals


def _baked_step_inputs(vals: dict[str, np.ndarray], baked, dt) -> dict[str, np.ndarray]:
    """The values pid_step computes with: baked-in gains and period replace the random ones."""
    out = dict(vals)
    if baked is not None:
        out["kp"], out["ki"] = np.asarray(baked[0], float), np.asarray(baked[1], float)
        out["alpha"] = np.array([baked[2]])
    if dt is not None:
        out["dt"] = np.array([dt])
    return out


def _build_and_run(result: CodegenResult, cc: str, flags: Sequence[str], run_example: bool
                   ) -> ctypes.CDLL | None:
    """Compile the sources once (a shared library with ``flags``, cached by content), link the
    example against it (or build it with :data:`CFLAGS` when ``flags`` differ), run it."""
    out = result.out_dir
    sources = {fn: (out / fn).read_text() for fn in result.files
               if fn.endswith((".c", ".h")) and fn != "example_main.c"}
    try:
        path = compiled_library(sources, name=result.prefix, flags=tuple(flags), compiler=cc,
                                compile=[f"{result.prefix}.c"])
    except CompilerError as exc:
        result.notes.append(f"compile failed: {str(exc)[:2000]}")
        return None
    if tuple(flags) == CFLAGS:  # the library is the documented build: link the example to it
        cmd = [cc, *CFLAGS, "-o", "example_main", "example_main.c", str(path),
               f"-Wl,-rpath,{path.parent}", "-lm"]
    else:
        cmd = [cc, *CFLAGS, "-o", "example_main", "example_main.c", f"{result.prefix}.c", "-lm"]
    proc = subprocess.run(cmd, cwd=out, capture_output=True, text=True, timeout=600)
    result.compiled = proc.returncode == 0
    if not result.compiled:
        result.notes.append(f"compile failed: {proc.stderr.strip()[:2000]}")
        return None
    if run_example:
        run = subprocess.run([str(out / "example_main")], capture_output=True, text=True,
                             timeout=60)
        result.example_ran = run.returncode == 0
        result.example_output = run.stdout.strip()
    return ctypes.CDLL(str(path))


def verify_c(result: CodegenResult, model: EulerLagrangeModel | NumericModel, *,
             states: int = 8, seed: int = 0, run_example: bool = True,
             flags: Sequence[str] = CFLAGS) -> CodegenResult:
    """Compile, run the example, load the library and compare with SymPy at random states.

    Fills ``compiled``, ``example_ran``, ``example_output``, ``errors``, ``max_error``,
    ``verified_against`` and ``states_checked`` of ``result`` (and returns it). Without a C
    compiler the CasADi SX functions are compared instead, and ``compiled`` stays False.
    ``flags`` are those of the library that is loaded back and compared (the example is always
    built with :data:`CFLAGS`); pass e.g. ``-O3 -ffast-math`` to check that such a build still
    meets the tolerance. The sources are compiled once (with :data:`CFLAGS`, the example is
    linked against that library), while the 40-digit reference is evaluated -- once per state
    for every function, which all read the same q and qd.
    """
    nm = model if isinstance(model, NumericModel) else numeric_model(model, result.parametric)
    cc = find_compiler()
    built: list[Any] = [None, None]  # the library, or what the build raised
    build = None
    if cc is None:
        result.notes.append("no C compiler found: the CasADi SX functions were verified "
                            "instead of the generated C")
    else:  # the compiler runs while the reference is evaluated (it waits in a subprocess)
        def compile_and_run() -> None:
            try:
                built[0] = _build_and_run(result, cc, flags, run_example)
            except BaseException as exc:  # handed to the caller's thread below
                built[1] = exc

        build = threading.Thread(target=compile_and_run, name="verify_c-build")
        build.start()
    ref = _Reference(nm)
    rng = np.random.default_rng(seed)
    qs = nm.model.sample_states(states, seed=seed)
    g = result.gains
    baked = None if g is None else (g.kp, g.ki, g.alpha)
    step = nm.controller_step(gains=g, dt=result.dt)
    casadi_fns = {"pid_step": step, **nm.fn.as_dict()}
    cases = []
    try:
        for q in qs:
            state = _state_inputs(nm, rng, q, baked, result.dt)
            p = state.get("p", np.zeros(0))
            for f in result.functions:
                vals = (_baked_step_inputs(state, baked, result.dt) if f.name == "pid_step"
                        else state)
                cases.append((f, vals, ref.evaluate(f.name, vals, p)))
    finally:
        if build is not None:
            build.join()
    if built[1] is not None:
        raise built[1]
    lib = built[0]
    errors = {f.name: 0.0 for f in result.functions}
    for f, vals, expected in cases:
        if lib is not None:
            got = _call_c(lib, f, vals)
        else:
            fn = casadi_fns[f.name]
            outs = fn.call([ca.DM(vals[a]) for a, _ in f.inputs])
            got = [np.asarray(o).ravel(order="F") for o in outs]
        for g_, r_ in zip(got, expected, strict=True):
            errors[f.name] = max(errors[f.name], _rel_error(g_, r_))
    result.errors = errors
    result.max_error = max(errors.values())
    result.states_checked = states
    result.verified_against = ("compiled C vs " if lib is not None
                               else "CasADi SX functions vs ") + ref.label
    return result


def _call_c(lib: ctypes.CDLL, f: GeneratedFunction, vals: dict[str, np.ndarray]):
    cfun = getattr(lib, f.c_name)
    args: list[Any] = []
    keep = []
    argtypes = []
    for a, s in f.inputs:
        if s == 1 and a in ("alpha", "dt"):
            args.append(ctypes.c_double(float(vals[a][0])))
            argtypes.append(ctypes.c_double)
        else:
            arr = np.ascontiguousarray(vals[a], dtype=np.float64)
            keep.append(arr)
            args.append(arr.ctypes.data_as(ctypes.POINTER(ctypes.c_double)))
            argtypes.append(ctypes.POINTER(ctypes.c_double))
    outs = []
    for _, s in f.outputs:
        arr = np.zeros(s)
        outs.append(arr)
        args.append(arr.ctypes.data_as(ctypes.POINTER(ctypes.c_double)))
        argtypes.append(ctypes.POINTER(ctypes.c_double))
    cfun.argtypes = argtypes
    cfun.restype = ctypes.c_int
    status = cfun(*args)
    if status != 0:
        raise RuntimeError(f"{f.c_name} returned {status}")
    return outs


def codegen(model: EulerLagrangeModel | NumericModel, out_dir: str | Path, *, gains: Any = None,
            dt: float | None = None, parametric: bool = False, verify: bool = True,
            states: int = 8, seed: int = 0) -> CodegenResult:
    """:func:`generate_c` then (by default) :func:`verify_c`; what ``elgain codegen`` runs."""
    result = generate_c(model, out_dir, gains=gains, dt=dt, parametric=parametric)
    if verify:
        verify_c(result, model, states=states, seed=seed)
    return result
