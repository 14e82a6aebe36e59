"""Reading, checking and rewriting URDF files.

Pinocchio loads inertias it should reject and yourdfpy writes files urdfdom half-reads, so every
URDF passes through here: parsed with the standard library, checked, and (for payload studies)
rewritten through yourdfpy with the repairs docs/model.md lists.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ddrobot.errors import InputError
from ddrobot.inertia import validate_inertia

__all__ = [
    "BUNDLED_URDF",
    "SUPPORTED_JOINTS",
    "LinkInertial",
    "check_tree",
    "find_link",
    "link_inertial",
    "parse_urdf",
    "read_urdf_text",
    "restore_mimic",
]

BUNDLED_URDF = Path(__file__).resolve().parent.parent / "urdf" / "ddr_vacuum_robot.urdf"

SUPPORTED_JOINTS = ("revolute", "continuous", "prismatic", "fixed")


@dataclass(frozen=True)
class LinkInertial:
    """A link's inertial element: mass (kg), CG position (m) and CG tensor (kg m²) in the link frame."""

    mass: float
    com: np.ndarray
    rotation: np.ndarray
    tensor: np.ndarray


def _floats(text: str | None, n: int, where: str) -> np.ndarray:
    if text is None:
        return np.zeros(n)
    try:
        values = np.array([float(v) for v in text.split()])
    except ValueError:
        raise InputError(f"{where}: {text!r} is not {n} numbers") from None
    if values.shape != (n,):
        raise InputError(f"{where}: {text!r} is not {n} numbers")
    return values


def _attr_float(elem: ET.Element, key: str, where: str, default: float | None = None) -> float:
    text = elem.get(key)
    if text is None:
        if default is None:
            raise InputError(f"{where}: missing attribute {key!r}")
        return default
    try:
        return float(text)
    except ValueError:
        raise InputError(f"{where}: {key}={text!r} is not a number") from None


def read_urdf_text(path: str | os.PathLike[str] | None) -> tuple[str, Path]:
    """Read a URDF file (default: the bundled robot); a missing file is an InputError."""
    p = Path(path).resolve() if path is not None else BUNDLED_URDF
    if not p.is_file():
        raise InputError(f"urdf: file {str(p)!r} does not exist")
    return p.read_text(), p


def parse_urdf(xml: str, source: str = "urdf") -> ET.Element:
    """Parse URDF text and check joint types and inertias; returns the XML root."""
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as exc:
        raise InputError(f"{source}: malformed XML ({exc})") from None
    if root.tag != "robot":
        raise InputError(f"{source}: root element is <{root.tag}>, a URDF needs <robot>")
    for joint in root.iter("joint"):
        if joint.find("parent") is None:  # <joint> inside <transmission> has no parent
            continue
        jtype = joint.get("type")
        if jtype not in SUPPORTED_JOINTS:
            raise InputError(
                f"{source}: joint {joint.get('name')!r} has type {jtype!r}; supported: "
                f"{', '.join(SUPPORTED_JOINTS)} (mimic allowed)"
            )
    check_tree(root, source)
    for link in root.iter("link"):
        inertial = link_inertial(link, source)
        if inertial is not None:
            validate_inertia(f"{source}: link {link.get('name')!r}", inertial.mass, inertial.tensor)
    return root


def _unique_names(root: ET.Element, tag: str, source: str) -> list[str]:
    """The names of the ``<tag>`` elements, in order; InputError for a missing or repeated one."""
    names: list[str] = []
    for elem in root.findall(tag):
        name = elem.get("name")
        if not name:
            raise InputError(f"{source}: a <{tag}> has no name; every {tag} needs a unique name")
        if name in names:
            raise InputError(f"{source}: {tag} name {name!r} appears twice; {tag} names must be unique")
        names.append(name)
    return names


def check_tree(root: ET.Element, source: str = "urdf") -> None:
    """InputError unless the URDF's links and joints form one tree: unique link and joint names,
    every joint's parent and child an existing link, every link the child of at most one joint, one
    root link, no kinematic loop. Pinocchio (urdfdom) prints a multi-line message for most of these
    and crashes the process on a loop, so this runs before it reads the text."""
    links = _unique_names(root, "link", source)
    if not links:
        raise InputError(f"{source}: no <link>; a URDF needs at least one link")
    known = set(links)
    parent_of: dict[str, tuple[str, str]] = {}  # child link -> (joint, parent link)
    for joint, name in zip(root.findall("joint"), _unique_names(root, "joint", source), strict=True):
        ends = {}
        for end in ("parent", "child"):
            elem = joint.find(end)
            link = None if elem is None else elem.get("link")
            if not link:
                raise InputError(f"{source}: joint {name!r} has no <{end} link=...>; a joint needs both ends")
            if link not in known:
                raise InputError(
                    f"{source}: joint {name!r} has {end} link {link!r}, which does not exist; links: "
                    f"{', '.join(links)}"
                )
            ends[end] = link
        if ends["parent"] == ends["child"]:
            raise InputError(
                f"{source}: joint {name!r} joins link {ends['child']!r} to itself; parent and child must "
                "differ"
            )
        if ends["child"] in parent_of:
            other = parent_of[ends["child"]][0]
            raise InputError(
                f"{source}: link {ends['child']!r} is the child of joints {other!r} and {name!r} (a "
                "kinematic loop or two parents); a URDF is a tree: each link the child of at most one joint"
            )
        parent_of[ends["child"]] = (name, ends["parent"])
    roots = [link for link in links if link not in parent_of]
    if len(roots) > 1:
        raise InputError(
            f"{source}: {len(roots)} root links ({', '.join(roots)}); a URDF is one tree: every link but "
            "the base is the child of a joint"
        )
    for link in links:  # one parent each: a link that never reaches the root is on a loop
        seen, at = {link}, link
        while at in parent_of:
            at = parent_of[at][1]
            if at in seen:
                joint = parent_of[at][0]
                raise InputError(
                    f"{source}: joint {joint!r} closes a kinematic loop through link {at!r}; a URDF is a "
                    "tree (a closed chain cannot be described; cut it and drive the cut joint as a mimic)"
                )
            seen.add(at)


def link_inertial(link: ET.Element, source: str = "urdf") -> LinkInertial | None:
    """The inertial of a ``<link>`` element, or None when it has none."""
    elem = link.find("inertial")
    if elem is None:
        return None
    where = f"{source}: link {link.get('name')!r}"
    mass_elem = elem.find("mass")
    mass = 0.0 if mass_elem is None else _attr_float(mass_elem, "value", f"{where} <mass>")
    tensor = np.zeros((3, 3))
    i_elem = elem.find("inertia")
    if i_elem is not None:
        names = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
        ixx, ixy, ixz, iyy, iyz, izz = (_attr_float(i_elem, k, f"{where} <inertia>", 0.0) for k in names)
        tensor = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    origin = elem.find("origin")
    xyz = _floats(origin.get("xyz") if origin is not None else None, 3, f"{where} origin xyz")
    rpy = _floats(origin.get("rpy") if origin is not None else None, 3, f"{where} origin rpy")
    return LinkInertial(mass=mass, com=xyz, rotation=rpy_matrix(rpy), tensor=tensor)


def rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """The rotation of a URDF ``rpy`` (rad): roll about x, then pitch about y, then yaw about z,
    all about the fixed axes, R = Rz(yaw) Ry(pitch) Rx(roll)."""
    (cr, cp, cy), (sr, sp, sy) = np.cos(rpy), np.sin(rpy)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])  # fmt: skip


def find_link(root: ET.Element, name: str) -> ET.Element:
    """The ``<link>`` element called ``name``."""
    for link in root.iter("link"):
        if link.get("name") == name:
            return link
    names = [link.get("name") for link in root.iter("link")]
    raise InputError(f"urdf: no link named {name!r}; links: {', '.join(map(str, names))}")


def restore_mimic(written: str, original: ET.Element) -> str:
    """Put back the ``<mimic>`` elements that yourdfpy 0.0.60 drops when writing."""
    root = ET.fromstring(written)
    mimics = {j.get("name"): j.find("mimic") for j in original.iter("joint") if j.find("mimic") is not None}
    for joint in root.iter("joint"):
        mimic = mimics.get(joint.get("name"))
        if mimic is not None and joint.find("mimic") is None:
            joint.append(ET.Element("mimic", dict(mimic.attrib)))
    return ET.tostring(root, encoding="unicode")
