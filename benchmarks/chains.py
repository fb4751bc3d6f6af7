"""N-joint spatial serial chains as URDF text, for the long-chain benchmarks.

:func:`chain_urdf` writes a fixed-base chain of ``n`` revolute joints whose axes point in
random (seeded) non-planar directions, so that no two consecutive axes are parallel or
perpendicular by construction and nothing in the dynamics folds away by symmetry. The links
are solid aluminium-like cylinders whose size and mass shrink along the chain (a heavy shoulder,
a light wrist, as on real arms): link i has length 0.30 -> 0.08 m, radius 0.06 -> 0.025 m and
mass m = rho pi r^2 h with rho = 2700 kg/m^3 plus a motor of 1.5 -> 0.2 kg at the joint end,
about 0.5 to 5 kg per link. Inertias are computed from those shapes (cylinder about its centre
of mass, motor as a point mass, combined by the parallel axis theorem), then turned by a small
random rotation (the products of inertia a CAD export has), so every tensor is positive
definite and realistic. Each joint sits at the end of the previous link, with an origin
rotation (rpy) drawn at random; the axis is a random unit vector of the joint frame.

Run ``python benchmarks/chains.py 20 > chain20.urdf`` to write one.
"""

from __future__ import annotations

import math
import sys

import numpy as np

__all__ = ["chain_urdf"]

RHO = 2700.0  # kg/m^3 (aluminium)


def _f(*values: float) -> str:
    """Plain shortest round-trip decimals (numpy scalars repr as np.float64(...))."""
    return " ".join(repr(float(v)) for v in values)


def _rpy_matrix(r: float, p: float, y: float) -> np.ndarray:
    cr, sr, cp, sp_, cy, sy = (math.cos(r), math.sin(r), math.cos(p), math.sin(p),
                               math.cos(y), math.sin(y))
    return np.array([[cy * cp, cy * sp_ * sr - sy * cr, cy * sp_ * cr + sy * sr],
                     [sy * cp, sy * sp_ * sr + cy * cr, sy * sp_ * cr - cy * sr],
                     [-sp_, cp * sr, cp * cr]])


def _link(i: int, n: int, rng: np.random.Generator) -> tuple[float, np.ndarray, np.ndarray,
                                                             float]:
    """Mass, centre of mass, inertia about it (joint frame) and length of link i."""
    f = i / max(n - 1, 1)  # 0 at the shoulder, 1 at the wrist
    h = 0.30 - 0.22 * f
    r = 0.06 - 0.035 * f
    m_tube = RHO * math.pi * r * r * h
    m_motor = 1.5 - 1.3 * f
    # cylinder along z from 0 to h; motor at the far end (it drives the next joint)
    c_tube, c_motor = np.array([0.0, 0.0, h / 2]), np.array([0.0, 0.0, h])
    m = m_tube + m_motor
    com = (m_tube * c_tube + m_motor * c_motor) / m
    I_tube = np.diag([m_tube * (3 * r * r + h * h) / 12] * 2 + [m_tube * r * r / 2])
    inertia = np.zeros((3, 3))
    for mk, ck, Ik in ((m_tube, c_tube, I_tube), (m_motor, c_motor, np.zeros((3, 3)))):
        d = ck - com
        inertia += Ik + mk * (d @ d * np.eye(3) - np.outer(d, d))
    # a motor is not a point: give it the inertia of a small disc so the tensor stays PD
    inertia += np.diag([1e-4, 1e-4, 2e-4]) * m_motor
    tilt = _rpy_matrix(*rng.normal(scale=0.05, size=3))
    return m, com, tilt @ inertia @ tilt.T, h


def chain_urdf(n: int, seed: int = 0, name: str | None = None) -> str:
    """URDF text of an ``n``-joint spatial serial chain (see the module docstring).

    Parameters
    ----------
    n : int
        Number of revolute joints (>= 1).
    seed : int
        Seed of the random axes, origin rotations and inertia tilts.
    name : str, optional
        Robot name; default ``chain<n>``.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    rng = np.random.default_rng(seed)
    name = name or f"chain{n}"
    lines = ['<?xml version="1.0"?>', f'<robot name="{name}">',
             '  <link name="base_link"/>']
    parent, offset = "base_link", 0.1
    for i in range(n):
        m, com, inertia, h = _link(i, n, rng)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        rpy = rng.uniform(-math.pi, math.pi, size=3)
        effort = round(200.0 * (1 - 0.8 * i / max(n - 1, 1)), 1)
        child = f"link{i + 1}"
        lines += [
            f'  <joint name="j{i + 1}" type="revolute">',
            f'    <parent link="{parent}"/>',
            f'    <child link="{child}"/>',
            f'    <origin xyz="0 0 {_f(offset)}" rpy="{_f(*rpy)}"/>',
            f'    <axis xyz="{_f(*axis)}"/>',
            f'    <limit lower="-2.9" upper="2.9" effort="{effort}" velocity="2.0"/>',
            '  </joint>',
            f'  <link name="{child}">',
            '    <inertial>',
            f'      <origin xyz="{_f(*com)}" rpy="0 0 0"/>',
            f'      <mass value="{_f(m)}"/>',
            f'      <inertia ixx="{_f(inertia[0, 0])}" ixy="{_f(inertia[0, 1])}" '
            f'ixz="{_f(inertia[0, 2])}" iyy="{_f(inertia[1, 1])}" iyz="{_f(inertia[1, 2])}" '
            f'izz="{_f(inertia[2, 2])}"/>',
            '    </inertial>',
            '  </link>',
        ]
        parent, offset = child, h
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.stdout.write(chain_urdf(int(sys.argv[1]) if len(sys.argv) > 1 else 20,
                                int(sys.argv[2]) if len(sys.argv) > 2 else 0))
