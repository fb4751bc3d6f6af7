"""Exact PSD conditions of 3 x 3 blocks: all seven principal minors, not the leading ones."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from elgain_opt.certify.joint_blocks import t_block
from elgain_opt.design.psd import psd3_minors


def test_leading_minors_would_not_be_exact_but_principal_minors_are():
    A = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, -1.0]]  # leading minors all 0, not PSD
    assert min(psd3_minors(A)) < 0
    assert min(psd3_minors(np.eye(3).tolist())) >= 0


@given(st.lists(st.floats(-3, 3), min_size=6, max_size=6),
       st.floats(0.05, 3.0), st.booleans())
def test_principal_minors_decide_psd_exactly(entries, gap, psd):
    a, b, c, d, e, f = entries
    A = np.array([[a, b, c], [b, d, e], [c, e, f]])
    lam = np.linalg.eigvalsh(A)[0]
    # shift so the smallest eigenvalue is +gap (PSD) or -gap (not), away from the boundary
    A = A + ((gap if psd else -gap) - lam) * np.eye(3)
    Af = [[Fraction(float(x)) for x in row] for row in A]
    assert (min(psd3_minors(Af)) >= 0) == psd


@given(st.floats(1.0, 100.0), st.floats(0.1, 0.49), st.floats(-0.5, 0.5))
def test_epigraph_of_lambda_min_T_is_exact(kp, ratio, rel):
    ki = ratio * kp * kp  # K_P^2 > 2 K_I
    T = np.array(t_block(kp, ki), dtype=float)
    lam = np.linalg.eigvalsh(T)[0]
    t = lam * (1 + rel)
    if abs(rel) < 1e-3:
        return
    shifted = (T - t * np.eye(3)).tolist()
    scale = np.diag(T).tolist()
    assert (min(psd3_minors(shifted, scale)) >= 0) == (t <= lam)
