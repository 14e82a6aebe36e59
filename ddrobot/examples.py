"""Robots of example-robot-data by name (``robot.example``): the fixed-base arms it ships.

example-robot-data (a dependency) installs its URDFs and meshes under
``<site-packages>/cmeel.prefix/share/example-robot-data/robots``; its URDFs name meshes as
``package://example-robot-data/robots/...``, which the share folder resolves (:func:`package_dir`).
"""

from __future__ import annotations

import sysconfig
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from ddrobot.errors import InputError

__all__ = ["EXAMPLES", "Example", "example", "package_dir"]


@dataclass(frozen=True)
class Example:
    """A robot of example-robot-data: its URDF (relative to the robots folder), the joints held
    fixed (a gripper's fingers) and the frame the metrics follow by default."""

    urdf: str
    tool_frame: str
    locked_joints: tuple[str, ...] = ()


EXAMPLES: dict[str, Example] = {
    "ur3": Example("ur_description/urdf/ur3_robot.urdf", "tool0"),
    "ur5": Example("ur_description/urdf/ur5_robot.urdf", "tool0"),
    "ur10": Example("ur_description/urdf/ur10_robot.urdf", "tool0"),
    "panda": Example(
        "panda_description/urdf/panda.urdf", "panda_hand_tcp", ("panda_finger_joint1", "panda_finger_joint2")
    ),
    "double_pendulum": Example("double_pendulum_description/urdf/double_pendulum.urdf", "link2"),
    "z1": Example("z1_description/urdf/z1.urdf", "link06", ("jointGripper",)),
    "xarm7": Example("xarm_description/urdf/xarm7.urdf", "link7"),
    "so100": Example("so_arm_description/urdf/so100.urdf", "jaw", ("gripper",)),
    "so101": Example("so_arm_description/urdf/so101.urdf", "gripper_frame_link", ("gripper",)),
    "kinova": Example("kinova_description/robots/kinova.urdf", "j2s6s200_end_effector"),
}


@cache
def package_dir() -> Path:
    """The folder that ``package://example-robot-data/...`` resolves against (the share folder)."""
    for key in ("purelib", "platlib"):
        share = Path(sysconfig.get_paths()[key]) / "cmeel.prefix" / "share"
        if (share / "example-robot-data" / "robots").is_dir():
            return share
    raise InputError(
        "robot.example: example-robot-data's robots are not installed (pip install example-robot-data)"
    )


def example(name: str) -> tuple[Path, Example]:
    """The URDF path and the settings of the example robot ``name``."""
    if name not in EXAMPLES:
        raise InputError(f"robot.example: {name!r} is not allowed; use one of {', '.join(EXAMPLES)}")
    entry = EXAMPLES[name]
    path = package_dir() / "example-robot-data" / "robots" / entry.urdf
    if not path.is_file():
        raise InputError(f"robot.example: {name!r}: {path} is missing from example-robot-data")
    return path, entry
