"""The native library behind :meth:`NumericModel.compiled`: one shared library per model.

It holds, in one C file compiled once per content into the disk cache
(:func:`elgain_opt.numeric.cache.compiled_library`):

* CasADi's generated code of every Function, with its own calling convention, loaded back with
  :func:`casadi.external` (so the compiled Functions still work on MX symbols and in maps);
* per Function a *direct* entry ``elgain_direct_<name>(const double*..., double*...)`` that
  calls CasADi's code with fixed-size local work arrays and the joint angles as a local copy
  (as the documented API of :mod:`elgain_opt.numeric.c_code` does: the compiler then inlines
  CasADi's code, folds its NULL tests and fuses sin and cos of each angle into one ``sincos``);
* per Function a batch loop ``elgain_batch_<name>(N, in, stride, out)`` over the direct entry
  (called through :mod:`ctypes`; stride 0 broadcasts an input);
* where Python's and numpy's C headers are found, a CPython extension module (the same file,
  loaded with :mod:`importlib`) with one METH_FASTCALL function per one-state entry point:
  it reads float64 vectors of the right length straight from the numpy arrays, checks that
  every entry is finite, evaluates into a new numpy array and returns it -- or returns ``None``
  for anything else (lists, batches, other dtypes, NaN/inf, a wrong length), and the caller
  then takes the general, validating path, which raises the documented
  :class:`~elgain_opt.errors.ValidationError`. A one-state call so costs about what a call of
  a compiled binding costs (see the README's benchmark table), not CasADi's Python layer
  (tens of microseconds: argument conversion to DM and back).
"""

from __future__ import annotations

import ctypes
import importlib.machinery
import importlib.util
import re
import sys
import sysconfig
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from .cache import compiled_library
from .csource import static_helpers

__all__ = ["FastEntry", "NativeLibrary", "build_native", "python_headers"]

#: Inputs that carry joint angles: handed to CasADi's code as a local copy (see module doc).
ANGLE_INPUTS = ("q", "x")
#: Scalar inputs passed as Python numbers; ``dt`` must also be positive.
_SCALARS = {"alpha": False, "dt": True}


@dataclass(frozen=True)
class FastEntry:
    """How one Function is exposed to Python for one-state calls.

    ``optional`` names the vector inputs that may be ``None`` (read as zeros, e.g. the
    disturbance ``d``); ``p0`` is the default parameter vector of a parametric model (the
    last input ``p`` may then be ``None``). With ``matrix`` the outputs come back as C-ordered
    (rows, cols) arrays (also 1 x 1), else as vectors (rows,); several outputs as a tuple.
    """

    name: str
    optional: tuple[str, ...] = ()
    p0: tuple[float, ...] | None = None
    matrix: bool = False


@dataclass
class NativeLibrary:
    """A loaded twin library: its path, the ctypes batch loops and the fast module."""

    path: Path
    batch: dict[str, Any]
    fast: Any | None
    handle: ctypes.CDLL


def python_headers() -> list[str] | None:
    """Include directories of Python.h and numpy's arrayobject.h, or None if either is
    missing (the twin is then built without its extension module)."""
    inc = sysconfig.get_paths().get("include")
    if not inc or not (Path(inc) / "Python.h").exists():
        return None
    np_inc = Path(np.get_include())
    if not (np_inc / "numpy" / "arrayobject.h").exists():
        return None
    dirs = [inc]
    plat = sysconfig.get_paths().get("platinclude")
    if plat and plat != inc:
        dirs.append(plat)
    return [*dirs, str(np_inc)]


def _entry_points(source: str) -> dict[str, str]:
    """Exported CasADi name -> the static function that holds its body (``casadi_fK``)."""
    pat = re.compile(r"CASADI_SYMBOL_EXPORT int (\w+)\(const casadi_real\*\* arg, "
                     r"casadi_real\*\* res, casadi_int\* iw, casadi_real\* w, int mem\)\{\n"
                     r"  return (casadi_f\d+)\(arg, res, iw, w, mem\);")
    return {m.group(1): m.group(2) for m in pat.finditer(source)}


def _direct(f: ca.Function, body: str) -> list[str]:
    """``static inline int elgain_direct_<name>(inputs..., outputs...)``."""
    name = f.name()
    ins = [f"const double* a{i}" for i in range(f.n_in())]
    outs = [f"double* r{i}" for i in range(f.n_out())]
    lines = [f"static inline int elgain_direct_{name}({', '.join(ins + outs)}) {{",
             f"  const casadi_real* arg[{max(1, f.sz_arg())}];",
             f"  casadi_real* res[{max(1, f.sz_res())}];",
             f"  casadi_int iw[{max(1, f.sz_iw())}];",
             f"  casadi_real w[{max(1, f.sz_w())}];"]
    for i in range(f.n_in()):
        if f.name_in(i) in ANGLE_INPUTS:
            size = f.numel_in(i)
            lines.append(f"  double c{i}[{size}];")
            # element by element: see c_code._wrappers (store forwarding)
            lines += [f"  c{i}[{k}] = a{i}[{k}];" for k in range(size)]
            lines.append(f"  arg[{i}] = c{i};")
        else:
            lines.append(f"  arg[{i}] = a{i};")
    lines += [f"  res[{i}] = r{i};" for i in range(f.n_out())]
    lines += [f"  return {body}(arg, res, iw, w, 0);", "}", ""]
    return lines


def _batch(f: ca.Function) -> list[str]:
    """``int elgain_batch_<name>(N, in, stride, out)``: the direct entry over N states.

    For an unrolled (SX) Function the loop is ``flatten``-ed: CasADi's code is inlined into it
    (its static body is also called from CasADi's own entry point, so the compiler would keep
    one shared out-of-line copy), which is what lets the local copy of the angles pay off
    (one sincos per angle, no NULL tests) -- the documented C API's speed, per state, in a
    batch. The loops of long chains (MX) call their joint steps many times and stay calls.
    """
    name = f.name()
    args = [f"in[{i}] + (long)k * stride[{i}]" for i in range(f.n_in())]
    args += [f"out[{i}] + (long)k * {f.numel_out(i)}" for i in range(f.n_out())]
    flatten = "ELGAIN_FLATTEN " if f.is_a("SXFunction") else ""
    return [f"{flatten}int elgain_batch_{name}(int N, const double** in, const int* stride, "
            "double** out) {",
            "  int k, status;",
            "  for (k = 0; k < N; ++k) {",
            f"    status = elgain_direct_{name}({', '.join(args)});",
            "    if (status) return status;",
            "  }",
            "  return 0;",
            "}", ""]


_PY_HELPERS = r"""
/* A float64, aligned, C-contiguous, native-endian vector of exactly len finite entries, or
 * NULL (the caller then returns None and Python takes the validating path). */
static const double* elgain_vec(PyObject* o, npy_intp len) {
  PyArrayObject* a;
  const double* p;
  npy_intp i;
  if (!PyArray_CheckExact(o)) return NULL;
  a = (PyArrayObject*)o;
  if (PyArray_TYPE(a) != NPY_DOUBLE || PyArray_NDIM(a) != 1 || PyArray_DIM(a, 0) != len
      || !PyArray_ISCARRAY_RO(a) || !PyArray_ISNOTSWAPPED(a)) return NULL;
  p = (const double*)PyArray_DATA(a);
  for (i = 0; i < len; ++i) if (!isfinite(p[i])) return NULL;
  return p;
}

/* A finite Python number (float, numpy float64 or int), positive if asked; 0 if not. */
static int elgain_scalar(PyObject* o, double* v, int positive) {
  if (PyFloat_CheckExact(o)) {
    *v = PyFloat_AS_DOUBLE(o);
  } else if (PyFloat_Check(o) || PyLong_CheckExact(o)) {
    *v = PyFloat_AsDouble(o);
    if (*v == -1.0 && PyErr_Occurred()) { PyErr_Clear(); return 0; }
  } else {
    return 0;
  }
  return isfinite(*v) && (!positive || *v > 0);
}

static PyObject* elgain_failed(PyObject** outs, int n, const char* name, int status) {
  int i;
  for (i = 0; i < n; ++i) Py_XDECREF(outs[i]);
  PyErr_Format(PyExc_RuntimeError, "compiled %s returned %d", name, status);
  return NULL;
}
"""


def _python_entry(f: ca.Function, entry: FastEntry) -> list[str]:
    """The METH_FASTCALL function ``name(inputs..., p=None)`` of the extension module."""
    name = f.name()
    n_in = f.n_in()
    parametric = entry.p0 is not None
    # every entry takes a trailing p: the parameter vector (None: the model's p0) of a
    # parametric model; for the others it must be None (else Python's path reports it)
    nargs = n_in + (0 if parametric else 1)
    lines = [f"static PyObject* elgain_py_{name}(PyObject* self, PyObject* const* args, "
             "Py_ssize_t nargs) {"]
    for i in range(n_in):
        if f.name_in(i) in _SCALARS:
            lines.append(f"  double s{i};")
        else:
            lines.append(f"  const double* a{i};")
    if parametric:
        p0 = ", ".join(repr(float(v)) for v in entry.p0)
        lines.append(f"  static const double p0[{max(1, len(entry.p0))}] = {{{p0}}};")
    for i in range(n_in):
        if f.name_in(i) in entry.optional:
            lines.append(f"  static const double z{i}[{f.numel_in(i)}] = {{0}};")
    n_out = f.n_out()
    lines.append(f"  PyObject* o[{n_out}] = {{NULL}};")
    lines.append("  int status;")
    matrix = [entry.matrix or f.size2_out(i) > 1 for i in range(n_out)]
    for i in range(n_out):
        rows, cols = f.size1_out(i), f.size2_out(i)
        if matrix[i]:
            lines.append(f"  double t{i}[{rows * cols}];")
            lines.append(f"  npy_intp d{i}[2] = {{{rows}, {cols}}};")
        else:
            lines.append(f"  npy_intp d{i}[1] = {{{rows}}};")
    lines += ["  (void)self;", f"  if (nargs != {nargs}) Py_RETURN_NONE;"]
    if not parametric:
        lines.append(f"  if (args[{n_in}] != Py_None) Py_RETURN_NONE;")
    for i in range(n_in):
        iname, size = f.name_in(i), f.numel_in(i)
        if iname in _SCALARS:
            lines.append(f"  if (!elgain_scalar(args[{i}], &s{i}, {int(_SCALARS[iname])})) "
                         "Py_RETURN_NONE;")
        elif parametric and i == n_in - 1:
            lines.append(f"  if (args[{i}] == Py_None) a{i} = p0;")
            lines.append(f"  else if (!(a{i} = elgain_vec(args[{i}], {size}))) Py_RETURN_NONE;")
        elif iname in entry.optional:
            lines.append(f"  if (args[{i}] == Py_None) a{i} = z{i};")
            lines.append(f"  else if (!(a{i} = elgain_vec(args[{i}], {size}))) Py_RETURN_NONE;")
        else:
            lines.append(f"  if (!(a{i} = elgain_vec(args[{i}], {size}))) Py_RETURN_NONE;")
    for i in range(n_out):
        ndim = 2 if matrix[i] else 1
        lines.append(f"  o[{i}] = PyArray_SimpleNew({ndim}, d{i}, NPY_DOUBLE);")
        lines.append(f"  if (!o[{i}]) return elgain_failed(o, {n_out}, \"{name}\", 0);")
    call = [f"&s{i}" if f.name_in(i) in _SCALARS else f"a{i}" for i in range(n_in)]
    for i in range(n_out):
        data = f"(double*)PyArray_DATA((PyArrayObject*)o[{i}])"
        call.append(f"t{i}" if matrix[i] else data)
    lines.append(f"  status = elgain_direct_{name}({', '.join(call)});")
    lines.append(f"  if (status) return elgain_failed(o, {n_out}, \"{name}\", status);")
    for i in range(n_out):
        rows, cols = f.size1_out(i), f.size2_out(i)
        if matrix[i]:  # CasADi's column-major block -> a C-ordered numpy matrix
            lines += [f"  {{ double* m = (double*)PyArray_DATA((PyArrayObject*)o[{i}]);",
                      "    int r, c;",
                      f"    for (r = 0; r < {rows}; ++r) for (c = 0; c < {cols}; ++c) "
                      f"m[r * {cols} + c] = t{i}[r + {rows} * c];",
                      "  }"]
    if n_out == 1:
        lines.append("  return o[0];")
    else:
        lines.append(f"  {{ PyObject* tup = PyTuple_New({n_out});")
        lines.append(f"    if (!tup) return elgain_failed(o, {n_out}, \"{name}\", 0);")
        lines += [f"    PyTuple_SET_ITEM(tup, {i}, o[{i}]);" for i in range(n_out)]
        lines += ["    return tup;", "  }"]
    lines += ["}", ""]
    return lines


def _module(module: str, fast: list[ca.Function]) -> list[str]:
    lines = ["static PyMethodDef elgain_methods[] = {"]
    lines += [f"  {{\"{f.name()}\", (PyCFunction)(void (*)(void))elgain_py_{f.name()}, "
              "METH_FASTCALL, NULL}," for f in fast]
    lines += ["  {NULL, NULL, 0, NULL}", "};", "",
              "static struct PyModuleDef elgain_module = {",
              f"  PyModuleDef_HEAD_INIT, \"{module}\", NULL, -1, elgain_methods,",
              "  NULL, NULL, NULL, NULL", "};", "",
              f"PyMODINIT_FUNC PyInit_{module}(void) {{",
              "  import_array();",
              "  return PyModule_Create(&elgain_module);",
              "}", ""]
    return lines


def twin_source(fns: list[ca.Function], fast: dict[str, FastEntry], module: str) -> str:
    """The C text of the twin library (the extension part under ``ELGAIN_PYTHON``)."""
    # casadi_int stays CasADi's own (long long): casadi.external checks its size
    cg = ca.CodeGenerator(f"{module}.c", {"with_header": False, "verbose": False})
    for f in fns:
        cg.add(f)
    casadi_code = static_helpers(cg.dump())
    bodies = _entry_points(casadi_code)
    lines = [
        f"/* {module}: compiled twin of a numeric model, generated by elgain_opt.",
        f" * Python {sys.version.split()[0]} ({sysconfig.get_config_var('EXT_SUFFIX')}), "
        f"numpy {np.__version__}, casadi {ca.__version__}. */",
        "#ifdef ELGAIN_PYTHON",
        "#define PY_SSIZE_T_CLEAN",
        "#include <Python.h>",
        "#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION",
        "#include <numpy/arrayobject.h>",
        "#endif",
        "#if defined(__GNUC__)",
        "#define ELGAIN_FLATTEN __attribute__((flatten))",
        "#else",
        "#define ELGAIN_FLATTEN",
        "#endif",
        casadi_code,
    ]
    for f in fns:
        lines += _direct(f, bodies.get(f.name(), f.name()))
        lines += _batch(f)
    exposed = [f for f in fns if f.name() in fast]
    lines += ["#ifdef ELGAIN_PYTHON", _PY_HELPERS]
    for f in exposed:
        lines += _python_entry(f, fast[f.name()])
    lines += _module(module, exposed)
    lines.append("#endif /* ELGAIN_PYTHON */")
    return "\n".join(lines) + "\n"


def build_native(fns: list[ca.Function], fast: dict[str, FastEntry], module: str
                 ) -> NativeLibrary:
    """Generate, compile (once per content, disk cache) and load the twin library.

    Parameters
    ----------
    fns : list of casadi.Function
        The Functions (their names become the library's symbols).
    fast : dict
        Function name -> :class:`FastEntry` for those exposed to one-state Python calls.
    module : str
        A C identifier: the library's and the extension module's name.
    """
    includes = python_headers()
    flags: tuple[str, ...] = ("-O2",)
    if includes is not None:
        flags += ("-DELGAIN_PYTHON", *(f"-I{d}" for d in includes))
    lib = compiled_library({f"{module}.c": twin_source(fns, fast, module)}, name=module,
                           flags=flags)
    handle = ctypes.CDLL(str(lib))
    batch = {}
    for f in fns:
        cfun = getattr(handle, f"elgain_batch_{f.name()}")
        cfun.argtypes = [ctypes.c_int, ctypes.POINTER(ctypes.c_void_p),
                         ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_void_p)]
        cfun.restype = ctypes.c_int
        batch[f.name()] = cfun
    module_obj = None
    if includes is not None:
        loader = importlib.machinery.ExtensionFileLoader(module, str(lib))
        spec = importlib.util.spec_from_file_location(module, str(lib), loader=loader)
        module_obj = importlib.util.module_from_spec(spec)
        loader.exec_module(module_obj)
    return NativeLibrary(path=lib, batch=batch, fast=module_obj, handle=handle)
