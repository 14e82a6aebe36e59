"""Payloads on the wafer link: in memory on a Pinocchio model, or written as a new URDF."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from ddrobot.atomic import atomic_write_text
from ddrobot.errors import InputError
from ddrobot.inertia import inertia_tensor, validate_inertia
from ddrobot.urdf_io import (
    LinkInertial,
    find_link,
    link_inertial,
    parse_urdf,
    read_urdf_text,
    restore_mimic,
)

__all__ = [
    "TABLE_I_WAFER_INERTIA",
    "TABLE_I_WAFER_MASS",
    "Payload",
    "replace_link_inertia",
    "spatial_inertia",
    "write_payload_urdf",
]

TABLE_I_WAFER_MASS = 0.058  # kg, a 200 mm wafer with the Table I inertia
TABLE_I_WAFER_INERTIA = 0.29e-3  # kg m², Table I payload CG inertia


@dataclass(frozen=True)
class Payload:
    """A payload carried at the wafer frame.

    Parameters
    ----------
    mass : float
        kg; 0 means an empty end effector.
    inertia : float or (3, 3) array
        CG inertia, kg m². A number is the moment about the vertical axis of a thin disk
        (in-plane moments half of it).
    offset : float or (3,) array
        Position of the payload's CG in the wafer frame, m. A number is along the end effector
        (radially outwards).
    """

    mass: float = TABLE_I_WAFER_MASS
    inertia: float | np.ndarray = TABLE_I_WAFER_INERTIA
    offset: float | np.ndarray = 0.0
    tensor: np.ndarray = field(init=False, repr=False, compare=False)
    com: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        tensor = inertia_tensor(self.inertia)
        off = np.asarray(self.offset, dtype=float)
        com = np.array([float(off), 0.0, 0.0]) if off.ndim == 0 else off
        if com.shape != (3,) or not np.all(np.isfinite(com)):
            raise InputError(f"payload.offset: {self.offset!r} is not allowed; give a number or 3 (m)")
        validate_inertia("payload", float(self.mass), tensor)
        object.__setattr__(self, "tensor", tensor)
        object.__setattr__(self, "com", com)

    def as_inertial(self) -> LinkInertial:
        """The payload as a link inertial in the wafer frame."""
        return LinkInertial(float(self.mass), self.com, np.eye(3), self.tensor)


def spatial_inertia(inertial: LinkInertial | None) -> pin.Inertia:
    """A URDF inertial as a Pinocchio spatial inertia in its link frame."""
    if inertial is None or inertial.mass == 0:
        return pin.Inertia.Zero()
    rotated = inertial.rotation @ inertial.tensor @ inertial.rotation.T
    return pin.Inertia(inertial.mass, inertial.com, rotated)


def replace_link_inertia(
    model: pin.Model, frame_name: str, old: LinkInertial | None, new: LinkInertial | None
) -> None:
    """Swap the inertia of the fixed link ``frame_name`` (merged into its parent body) in place."""
    if not model.existFrame(frame_name):
        raise InputError(f"payload: the model has no frame {frame_name!r}")
    frame = model.frames[model.getFrameId(frame_name)]
    joint = frame.parentJoint
    # in dynamic parameters (m, m c, I): removing a body's only link leaves zero mass, where
    # pin.Inertia's centre of mass c = (m c) / m would be NaN
    params = (
        model.inertias[joint].toDynamicParameters()
        - frame.placement.act(spatial_inertia(old)).toDynamicParameters()
        + frame.placement.act(spatial_inertia(new)).toDynamicParameters()
    )
    empty = abs(params[0]) <= 1e-12 * max(1.0, float(np.abs(params).max()))
    model.inertias[joint] = pin.Inertia.Zero() if empty else pin.Inertia.FromDynamicParameters(params)


def write_payload_urdf(
    payload: Payload,
    dst: str | os.PathLike[str],
    src: str | os.PathLike[str] | None = None,
    link: str = "wafer",
) -> Path:
    """Write a copy of a URDF whose ``link`` carries ``payload``, through yourdfpy.

    yourdfpy 0.0.60 drops ``<mimic>`` and may write numpy scalars as ``np.float64(...)``: values
    are set as Python floats, the mimic joints are restored, and the written text is re-parsed and
    checked before it replaces ``dst`` (atomically).
    """
    xml, path = read_urdf_text(src)
    original = parse_urdf(xml, str(path))
    find_link(original, link)
    import yourdfpy  # here: loading it (and trimesh) costs a second, and only this writer needs it

    robot = yourdfpy.URDF.load(
        str(path), build_scene_graph=False, build_collision_scene_graph=False, load_meshes=False
    )
    origin = np.eye(4)
    origin[:3, 3] = [float(v) for v in payload.com]
    robot.link_map[link].inertial = (
        None
        if payload.mass == 0
        else yourdfpy.Inertial(
            origin=origin,
            mass=float(payload.mass),
            inertia=np.array([[float(v) for v in row] for row in payload.tensor]),
        )
    )
    text = restore_mimic(robot.write_xml_string(), original)
    if "np.float" in text:
        raise RuntimeError("yourdfpy wrote numpy scalars that urdfdom cannot read")
    written = parse_urdf(text, str(dst))
    got = link_inertial(find_link(written, link))
    if payload.mass > 0 and (got is None or not np.isclose(got.mass, payload.mass, rtol=1e-12)):
        raise RuntimeError(f"payload mass did not round-trip through yourdfpy: {got}")
    n_mimic = len([j for j in original.iter("joint") if j.find("mimic") is not None])
    if len([j for j in written.iter("joint") if j.find("mimic") is not None]) != n_mimic:
        raise RuntimeError("mimic joints did not round-trip through yourdfpy")
    return atomic_write_text(dst, '<?xml version="1.0"?>\n' + text)
