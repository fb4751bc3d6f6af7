"""URDF import: ``load_urdf(path, locked_joints=None)`` -> :class:`EulerLagrangeModel`.

The file is parsed by yourdfpy (no scene graph, no meshes: only kinematics and inertials are
used). What is supported, and what is not:

* fixed-base serial chains of ``revolute``, ``continuous`` and ``prismatic`` joints; ``fixed``
  joints are folded in (the child link's inertial joins its parent's rigid body);
* ``locked_joints``: named movable joints held at q = 0 and folded in like fixed joints, which
  turns a tree (a gripper's fingers, a second arm) into a serial chain;
* joint limits become the model's ranges (continuous joints: [-pi, pi]); effort limits become
  ``model.torque_limits`` (specs use them as default torque limits); gravity is 9.81 m/s^2 along
  -z of the root link.

Everything else is a :class:`~elgain_opt.errors.ValidationError` naming the joint or link:
branching trees (with the joints to lock), closed chains (a link with two parents), mimic
joints, floating and planar joints (floating bases), unknown joint types, a moving link without
``<inertial>``, a zero-mass link with children, a non-positive-definite inertia tensor, and a
file that is not XML or not a URDF.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import sympy as sp

from ..errors import ValidationError
from .chain import (
    JOINT_KINDS,
    Body,
    Joint,
    SerialChain,
    chain_model,
    check_inertia,
    combine_inertials,
    exact_rotation,
)
from .euler_lagrange import EulerLagrangeModel
from .identities import exact_number

__all__ = ["load_urdf", "read_chain"]

_FLOATING = ("floating", "planar")


def load_urdf(path: str | Path, locked_joints: Sequence[str] | None = None,
              armature: Sequence[float] | float | None = None) -> EulerLagrangeModel:
    """Load a URDF serial chain as an Euler-Lagrange model (3.1).

    Parameters
    ----------
    path : str or pathlib.Path
        The ``.urdf`` file.
    locked_joints : sequence of str, optional
        Movable joints held fixed at zero (their links folded into their parents).
    armature : float or sequence of float, optional
        Reflected drive inertia per remaining joint (rotor inertia times gear ratio squared)
        added to M's diagonal; URDF has no field for it. It also certifies m_* (3.3).

    Returns
    -------
    EulerLagrangeModel
        Exact SymPy model for fewer than :data:`elgain_opt.model.chain.LAZY_MIN_JOINTS` joints;
        otherwise a model with CasADi terms and lazily built SymPy terms
        (:func:`elgain_opt.model.chain.chain_model`).

    Raises
    ------
    ValidationError
        For a missing or malformed file and every unsupported structure (see the module text).
    """
    chain = read_chain(path, locked_joints).with_armature(armature)
    return chain_model(chain, source=f"urdf:{Path(path)}")


# --------------------------------------------------------------------------------------------
# Parsing
# --------------------------------------------------------------------------------------------
def _parse(path: Path) -> Any:
    """yourdfpy's Robot for ``path``, with a clear error for what is not a URDF."""
    try:  # deferred: yourdfpy (and trimesh) only for URDF files, an optional extra
        import yourdfpy
        from lxml import etree
    except ImportError:
        raise ValidationError("model", "a model this installation can read (URDF files need "
                              "the 'urdf' extra)", str(path),
                              hint="pip install 'elgain_opt[urdf]'") from None

    if not path.is_file():
        raise ValidationError("model", "an existing .urdf file", str(path))
    # yourdfpy falls back to a "recover" parse on XML errors (and logs them); check first so
    # that a file that is not XML gets one clear message.
    try:
        root = etree.parse(str(path)).getroot()
    except etree.XMLSyntaxError as exc:
        raise ValidationError("urdf", "an XML file", f"{path.name}: {exc}") from None
    except OSError as exc:
        raise ValidationError("urdf", "a readable file", str(path), hint=str(exc)) from None
    if root.tag != "robot":
        raise ValidationError("urdf", "a <robot> root element", f"<{root.tag}> in {path.name}")
    if not root.get("name"):
        raise ValidationError("urdf", "a <robot name=...> attribute", "none")
    logger = logging.getLogger("yourdfpy")
    level = logger.level
    logger.setLevel(logging.CRITICAL)
    try:
        urdf = yourdfpy.URDF.load(str(path), build_scene_graph=False, load_meshes=False,
                                  build_collision_scene_graph=False,
                                  load_collision_meshes=False)
    except (KeyError, AttributeError, ValueError, TypeError, IndexError) as exc:
        raise ValidationError("urdf", "a valid URDF", f"{path.name}: {type(exc).__name__}: "
                              f"{exc}", hint="every <joint> needs name, type, <parent link> "
                              "and <child link>; every <link> a name") from None
    finally:
        logger.setLevel(level)
    return urdf.robot


def _pose(T: Any) -> tuple[np.ndarray, np.ndarray]:
    T = np.eye(4) if T is None else np.asarray(T, dtype=float)
    return T[:3, :3], T[:3, 3]


@dataclass
class _Tree:
    links: dict[str, Any]
    joints: list[Any]
    parent: dict[str, Any]          # link -> joint whose child it is
    children: dict[str, list[Any]]  # link -> joints whose parent it is
    root: str


def _tree(robot: Any) -> _Tree:
    links: dict[str, Any] = {}
    for link in robot.links:
        if link.name in links:
            raise ValidationError(f"link '{link.name}'", "a unique link name", "defined twice")
        links[link.name] = link
    seen: set[str] = set()
    parent: dict[str, Any] = {}
    children: dict[str, list[Any]] = {name: [] for name in links}
    for j in robot.joints:
        where = f"joint '{j.name}'"
        if j.name in seen:
            raise ValidationError(where, "a unique joint name", "defined twice")
        seen.add(j.name)
        for role, link in (("parent", j.parent), ("child", j.child)):
            if link not in links:
                raise ValidationError(f"{where}.{role}", "a link defined in the file", link)
        if j.child in parent:
            raise ValidationError(
                f"link '{j.child}'", "exactly one parent joint (closed kinematic chains are "
                "not supported)",
                f"the child of joints '{parent[j.child].name}' and '{j.name}'",
                hint="a URDF describes a tree; a loop-closing joint must be removed",
            )
        parent[j.child] = j
        children[j.parent].append(j)
    roots = [name for name in links if name not in parent]
    if len(roots) != 1:
        if not roots:
            raise ValidationError("urdf", "one root link (a tree)", "no root: every link has "
                                  "a parent, the joints form a closed chain",
                                  hint="closed kinematic chains are not supported")
        raise ValidationError("urdf", "one root link (a connected tree)",
                              f"{len(roots)} links without a parent: {', '.join(roots)}",
                              hint="connect them with fixed joints or remove them")
    reached, stack = set(), [roots[0]]
    while stack:
        name = stack.pop()
        reached.add(name)
        stack += [j.child for j in children[name]]
    if len(reached) != len(links):
        missing = sorted(set(links) - reached)
        raise ValidationError("urdf", "a tree reachable from the root link",
                              f"links {', '.join(missing)} are on a closed chain",
                              hint="closed kinematic chains are not supported")
    return _Tree(links, list(robot.joints), parent, children, roots[0])


# --------------------------------------------------------------------------------------------
# Folding into a serial chain
# --------------------------------------------------------------------------------------------
def _movable_below(tree: _Tree, link: str, moving: set[str]) -> list[str]:
    """Names of the movable joints in the subtree under ``link``, in document order."""
    out, stack = [], [link]
    while stack:
        name = stack.pop()
        for j in tree.children[name]:
            if j.name in moving:
                out.append(j.name)
            stack.append(j.child)
    order = {j.name: i for i, j in enumerate(tree.joints)}
    return sorted(out, key=order.__getitem__)


def _inertial_part(tree: _Tree, link_name: str, via: Any, moving: set[str],
                   R: np.ndarray, p: np.ndarray):
    """(mass, com, inertia) of a moving link in its body's frame, or None for a pure frame."""
    link = tree.links[link_name]
    where = f"link '{link_name}'"
    below = _movable_below(tree, link_name, moving)
    has_children = bool(tree.children[link_name])
    frame_ok = via.name not in moving and not below  # fixed to a body, moves nothing else
    inertial = link.inertial
    if inertial is None or inertial.mass is None:
        if frame_ok:
            return None
        why = (f"it moves with joint '{via.name}'" if via.name in moving else
               f"joints {', '.join(below)} below it move")
        raise ValidationError(f"{where}.inertial", "an <inertial> with <mass> and <inertia> "
                              f"({why})", "none", hint="add the link's mass properties")
    mass = float(inertial.mass)
    if not math.isfinite(mass) or mass < 0:
        raise ValidationError(f"{where}.mass", "a finite mass >= 0 [kg]", inertial.mass)
    if mass == 0:
        if frame_ok:
            return None
        if has_children:
            raise ValidationError(f"{where}.mass", "a positive mass for a link with children "
                                  "(zero-mass intermediate links are not supported)", 0.0,
                                  hint="give the link its mass, or fold it into a neighbour")
        raise ValidationError(f"{where}.mass", f"a positive mass (joint '{via.name}' moves "
                              "it and nothing else)", 0.0)
    if inertial.inertia is None:
        raise ValidationError(f"{where}.inertia", "an <inertia> element", "none")
    I_local = np.asarray(inertial.inertia, dtype=float)
    check_inertia(sp.ImmutableMatrix(I_local.tolist()).applyfunc(
        lambda v: exact_number(float(v))), where)
    Ri, pi = _pose(inertial.origin)
    Rb = exact_rotation(R, f"{where} (pose in its body)") * exact_rotation(
        Ri, f"{where}.inertial.origin")
    com = (sp.ImmutableMatrix([exact_number(float(v)) for v in p])
           + exact_rotation(R, where) * sp.ImmutableMatrix(
               [exact_number(float(v)) for v in pi]))
    I_exact = sp.ImmutableMatrix(3, 3, [exact_number(float(v)) for v in I_local.ravel()])
    I_exact = sp.ImmutableMatrix(3, 3, lambda a, b: I_exact[min(a, b), max(a, b)])
    return exact_number(mass), com, sp.ImmutableMatrix(Rb * I_exact * Rb.T)


def read_chain(path: str | Path, locked_joints: Sequence[str] | None = None) -> SerialChain:
    """Parse a URDF and fold it into a :class:`~elgain_opt.model.chain.SerialChain`.

    Raises
    ------
    ValidationError
        See :func:`load_urdf`.
    """
    path = Path(path)
    robot = _parse(path)
    tree = _tree(robot)
    by_name = {j.name: j for j in tree.joints}
    locked = tuple(dict.fromkeys(locked_joints or ()))
    for name in locked:
        if not isinstance(name, str) or name not in by_name:
            known = [j.name for j in tree.joints if j.type != "fixed"]
            raise ValidationError("locked_joints", f"names of movable joints of the URDF "
                                  f"({', '.join(known) or 'none'})", name)
    moving: set[str] = set()
    for j in tree.joints:
        where = f"joint '{j.name}'"
        if j.type in _FLOATING:
            raise ValidationError(
                f"{where}.type", "a fixed-base chain of revolute, continuous, prismatic and "
                "fixed joints", f"a {j.type} joint (a floating base)",
                hint="floating and planar joints are not supported; fix the base with a fixed "
                     "joint (or remove the world link's floating joint)")
        if j.type not in (*JOINT_KINDS, "fixed"):
            raise ValidationError(f"{where}.type", "one of revolute, continuous, prismatic, "
                                  "fixed", j.type)
        if j.type == "fixed" or j.name in locked:
            continue
        if j.mimic is not None:
            raise ValidationError(
                where, "no <mimic> (mimic joints are not supported)",
                f"mimics joint '{j.mimic.joint}'",
                hint=f"lock it, e.g. locked_joints=['{j.name}']; it is then held at 0")
        moving.add(j.name)
    if not moving:
        raise ValidationError("urdf", "at least one movable (not fixed or locked) joint",
                              "none", hint="nothing would move")

    joints: list[Joint] = []
    bodies: list[Body] = []
    # Walk the tree body by body. A body is a link reached by a movable joint (or the root)
    # plus every link hanging from it through fixed/locked joints, with poses in its frame.
    body_root, via = tree.root, None
    while True:
        members: list[tuple[str, np.ndarray, np.ndarray, Any]] = []
        exits: list[tuple[Any, np.ndarray, np.ndarray]] = []
        stack = [(body_root, np.eye(3), np.zeros(3), via)]
        while stack:
            name, R, p, arrived = stack.pop()
            members.append((name, R, p, arrived))
            for j in tree.children[name]:
                Rj, pj = _pose(j.origin)
                Rc, pc = R @ Rj, p + R @ pj
                if j.name in moving:
                    exits.append((j, Rc, pc))
                else:
                    stack.append((j.child, Rc, pc, j))
        if via is not None:
            parts = []
            for name, R, p, arrived in members:
                part = _inertial_part(tree, name, arrived, moving, R, p)
                if part is not None:
                    parts.append(part)
            mass, com, inertia = combine_inertials(parts)
            frames = tuple((name, exact_rotation(R, f"link '{name}' (pose in its body)"),
                            sp.ImmutableMatrix([exact_number(float(v)) for v in p]))
                           for name, R, p, _ in members)
            bodies.append(Body(name=body_root, mass=mass, com=com,
                               inertia=check_inertia(inertia, f"link '{body_root}' (with the "
                                                     "links fixed to it)"),
                               links=tuple(m[0] for m in members if
                                           tree.links[m[0]].inertial is not None)
                               or (body_root,), frames=frames))
        if not exits:
            break
        if len(exits) > 1:
            _branch_error(tree, members, moving)
        j, R, p = exits[0]
        lim = j.limit
        joints.append(Joint.create(
            j.name, j.type, j.axis if j.axis is not None else (1.0, 0.0, 0.0), rotation=R,
            translation=p, lower=None if lim is None else lim.lower,
            upper=None if lim is None else lim.upper,
            effort=None if lim is None else lim.effort))
        body_root, via = j.child, j
    return SerialChain(name=robot.name, joints=tuple(joints), bodies=tuple(bodies),
                       locked=locked)


def _branch_error(tree: _Tree, members: list, moving: set[str]) -> None:
    """Name the link where the chain branches and the joints to lock."""
    branches: list[list[str]] = []
    for name, *_ in members:  # the first link (from the body's root) with 2 moving branches
        branches = []
        for j in tree.children[name]:
            sub = [j.name] if j.name in moving else []
            if j.name not in moving:
                sub += _movable_below(tree, j.child, moving)
            if sub:
                branches.append(sub)
        if len(branches) > 1:
            break
    keep = max(branches, key=len)
    others = [jn for b in branches if b is not keep for jn in b]
    every = [jn for b in branches for jn in b]
    shown = "; ".join(f"[{', '.join(b)}]" for b in branches)
    raise ValidationError(
        f"link '{name}'", "a serial chain (one moving branch per link)",
        f"{len(branches)} moving branches: {shown}",
        hint=f"lock the joints of all branches but one, e.g. locked_joints={others} "
             f"(or all of them: locked_joints={every})",
    )
