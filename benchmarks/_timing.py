"""Timing helpers shared by the benchmarks."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

__all__ = ["C_FORWARD_DYNAMICS_LOOP", "best_of", "per_call"]


def best_of(fn: Callable[[], Any], repeat: int = 3) -> tuple[float, Any]:
    """Best wall time of ``repeat`` calls [s], and the last call's result."""
    best, out = math.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def per_call(fn: Callable[[], Any], number: int, repeat: int = 3) -> float:
    """Best-of-``repeat`` seconds per call of ``fn`` over ``number`` calls."""
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best


#: C harness timing one generated ``PREFIX_forward_dynamics`` call: ``./loop ITERS STATES``
#: prints ns per call (cycling over NSTATES states read from a file into a volatile array);
#: ``./loop ITERS STATES check`` prints the results instead (for agreement checks).
#: PREFIX, NJOINTS and NSTATES are substituted by the caller.
C_FORWARD_DYNAMICS_LOOP = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "PREFIX.h"
#define NJ NJOINTS
#define S NSTATES
static volatile double states[S][3 * NJ];
int main(int argc, char **argv) {
  long iters = argc > 1 ? atol(argv[1]) : 1000000L, k;
  double in[3 * NJ], d[NJ], out[NJ];
  volatile double sink = 0.0;
  struct timespec t0, t1;
  int i;
  FILE *f = fopen(argv[2], "r");
  for (k = 0; k < S; ++k) for (i = 0; i < 3 * NJ; ++i) {
    double v; if (fscanf(f, "%lf", &v) != 1) return 2; states[k][i] = v;
  }
  fclose(f);
  for (i = 0; i < NJ; ++i) d[i] = 0.0;
  if (argc > 3) {  /* print the results for the agreement check */
    for (k = 0; k < S; ++k) {
      for (i = 0; i < 3 * NJ; ++i) in[i] = states[k][i];
      PREFIX_forward_dynamics(in, in + NJ, in + 2 * NJ, d, out);
      for (i = 0; i < NJ; ++i) printf("%.17g ", out[i]);
      printf("\n");
    }
    return 0;
  }
  for (k = 0; k < iters / 10; ++k) {  /* warm-up */
    for (i = 0; i < 3 * NJ; ++i) in[i] = states[k % S][i];
    PREFIX_forward_dynamics(in, in + NJ, in + 2 * NJ, d, out);
    sink += out[0];
  }
  clock_gettime(CLOCK_MONOTONIC, &t0);
  for (k = 0; k < iters; ++k) {
    for (i = 0; i < 3 * NJ; ++i) in[i] = states[k % S][i];
    PREFIX_forward_dynamics(in, in + NJ, in + 2 * NJ, d, out);
    sink += out[0];
  }
  clock_gettime(CLOCK_MONOTONIC, &t1);
  printf("%.6f\n", ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / iters);
  return sink == 12345.678 ? 1 : 0;
}
"""
