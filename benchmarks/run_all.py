"""Run every benchmark and write one Markdown report of figures and ratios.

Usage (from the repository root)::

    python benchmarks/run_all.py                 # all benchmarks -> benchmarks/RESULTS.md
    python benchmarks/run_all.py dynamics certify  # a subset, by name (bench_<name>.py)
    python benchmarks/run_all.py --readme        # also refresh the table in README.md

Each ``benchmarks/bench_<name>.py`` defines ``run() -> dict`` (title, columns, rows, notes);
see benchmarks/README.md. The report starts with the machine it ran on. Benchmarks run in a
fresh, temporary compile cache so that compilation times are honest cold-cache figures.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

from _table import markdown  # noqa: E402

BEGIN, END = "<!-- benchmarks:begin -->", "<!-- benchmarks:end -->"


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        gcc = subprocess.run(["gcc", "--version"], capture_output=True, text=True,
                             timeout=10).stdout.splitlines()[0]
    except (OSError, IndexError, subprocess.TimeoutExpired):
        gcc = "no gcc"
    import casadi
    import numpy
    import sympy

    return (f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}; "
            f"Python {platform.python_version()}, casadi {casadi.__version__}, "
            f"sympy {sympy.__version__}, numpy {numpy.__version__}; {gcc}")


def load(path: Path):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="benchmarks to run (default: all)")
    ap.add_argument("--out", default=str(HERE / "RESULTS.md"), help="report path")
    ap.add_argument("--readme", action="store_true", help="refresh README.md's table too")
    args = ap.parse_args(argv)
    paths = sorted(HERE.glob("bench_*.py"))
    if args.names:
        wanted = {f"bench_{n}" if not n.startswith("bench_") else n for n in args.names}
        unknown = wanted - {p.stem for p in paths}
        if unknown:
            print(f"unknown benchmark(s): {', '.join(sorted(unknown))}; have "
                  f"{', '.join(p.stem[6:] for p in paths)}", file=sys.stderr)
            return 2
        paths = [p for p in paths if p.stem in wanted]
    stamp = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    sections = [f"Run {stamp} on: {machine()}.", ""]
    failed = []
    with tempfile.TemporaryDirectory() as cache:
        os.environ["ELGAIN_CACHE_DIR"] = cache
        for path in paths:
            print(f"== {path.stem}", file=sys.stderr, flush=True)
            t0 = time.perf_counter()
            try:
                result = load(path).run()
            except Exception as exc:  # report and go on: one broken benchmark is not all
                failed.append(path.stem)
                sections += [f"### {path.stem}", "", f"FAILED: {type(exc).__name__}: {exc}", ""]
                print(f"   failed: {exc}", file=sys.stderr)
                continue
            sections += [markdown(result), f"_{path.stem}: {time.perf_counter() - t0:.0f} s "
                         "wall time._", ""]
    report = "\n".join(sections)
    Path(args.out).write_text("# Benchmark results\n\n" + report)
    print(f"wrote {args.out}", file=sys.stderr)
    if args.readme:
        readme = ROOT / "README.md"
        text = readme.read_text()
        if BEGIN in text and END in text:
            head, rest = text.split(BEGIN, 1)
            _, tail = rest.split(END, 1)
            readme.write_text(head + BEGIN + "\n" + report + "\n" + END + tail)
            print("refreshed README.md", file=sys.stderr)
        else:
            print(f"README.md has no {BEGIN} ... {END} markers", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
