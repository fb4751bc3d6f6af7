"""``load_model``: one entry point for built-in robots, model files and URDFs."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ..errors import ValidationError
from .euler_lagrange import EulerLagrangeModel
from .modelfile import load_model_file
from .robots import BUILTIN_MODELS

__all__ = ["load_model"]


def load_model(name_or_path: str | Path | EulerLagrangeModel,
               locked_joints: Sequence[str] | None = None,
               armature: Sequence[float] | float | None = None) -> EulerLagrangeModel:
    """Load a model by built-in name, TOML model file or URDF.

    Parameters
    ----------
    name_or_path : str, pathlib.Path or EulerLagrangeModel
        ``"paper_2dof"``, ``"paper_2dof_nominal"``, a ``.toml`` model file or a ``.urdf``
        file. A model passes through unchanged.
    locked_joints : sequence of str, optional
        URDF joints held fixed at zero (to turn a tree, e.g. a gripper, into a serial chain).
    armature : float or sequence of float, optional
        URDF only: reflected drive inertia per joint added to M's diagonal (URDF has no field
        for it; ``planar_arm`` takes ``rotor_inertias``).

    Raises
    ------
    ValidationError
        For an unknown name, a missing file or a file that is not a valid model.
    """
    if isinstance(name_or_path, EulerLagrangeModel):
        return name_or_path
    text = str(name_or_path)
    if armature is not None and Path(text).suffix.lower() != ".urdf":
        raise ValidationError("armature", "only with a URDF model (model files write rotor "
                              "inertia into the kinetic energy)", armature)
    if text in BUILTIN_MODELS and not Path(text).exists():
        if locked_joints:
            raise ValidationError("locked_joints", "nothing for a built-in model",
                                  list(locked_joints))
        return BUILTIN_MODELS[text]()
    path = Path(text)
    suffix = path.suffix.lower()
    if suffix == ".urdf":
        from .urdf import load_urdf  # (and logging) only for a URDF: not a built-in's start-up

        return load_urdf(path, locked_joints=locked_joints, armature=armature)
    if locked_joints:
        raise ValidationError("locked_joints", "only with a URDF model", list(locked_joints))
    if suffix == ".toml":
        if not path.exists():
            raise ValidationError("model", "an existing model file", text)
        return load_model_file(path)
    raise ValidationError(
        "model", f"a built-in name ({', '.join(sorted(BUILTIN_MODELS))}), a .toml model file "
        "or a .urdf file", text,
    )
