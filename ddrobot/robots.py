"""The robot models a resolved scenario describes: the plant's true arm, the controller's
deliberately imperfect model and the arm as built (where the drive's springs are set).

Below the simulation, the scenario checks and the studies, which all build robots from scenarios.
"""

from __future__ import annotations

from typing import Any

from ddrobot.model import RobotModel
from ddrobot.payload import Payload

__all__ = ["build_robot", "robot_model_args"]


def robot_model_args(scenario: dict[str, Any]) -> dict[str, Any]:
    """The keyword arguments of :meth:`ddrobot.model.RobotModel.from_urdf` a scenario's robot table
    gives (its path, drive, tool frame, locked joints)."""
    robot = scenario["robot"]
    return {
        "drive": robot["drive"] or None,
        "tool_frame": robot["tool_frame"] or None,
        "locked_joints": tuple(robot["locked_joints"]),
    }


def _payload(mass: float, inertia: float, offset: float = 0.0) -> Payload:
    return Payload(mass=mass, inertia=inertia if mass > 0 else 0.0, offset=offset)


def build_robot(
    scenario: dict[str, Any], *, controller: bool, urdf_xml: str | None = None, as_built: bool = False
) -> RobotModel:
    """The plant's true arm, or (``controller=True``) the controller's deliberately imperfect model.

    ``as_built``: the plant's arm as the URDF describes it (its own wafer, mass_scale 1), which is
    where the flexible drive's springs are set.
    """
    robot = scenario["robot"]
    rotors, own_urdf = robot["rotor_inertia"], ""
    if as_built:
        payload, scale = None, 1.0
    elif controller:
        cm = scenario["controller"]["model"]
        if cm["urdf"]:  # the controller's own URDF (an identified model)
            urdf_xml, own_urdf = None, cm["urdf"]
        rotors = cm["rotor_inertia"] or rotors
        payload, scale = _payload(cm["payload_mass"], cm["payload_inertia"]), cm["mass_scale"]
        own = scenario["plant"]["payload"]["use_urdf"] and robot["tool_frame"] != "wafer"
        if cm["payload_mass"] == 0 and own:  # a robot without a wafer: its model keeps the URDF's tool link
            payload = None
    else:
        pl = scenario["plant"]["payload"]
        payload = None if pl["use_urdf"] else _payload(pl["mass"], pl["inertia"], pl["offset"])
        scale = scenario["plant"]["mass_scale"]
    return RobotModel.from_urdf(
        own_urdf or robot["urdf"],
        payload=payload,
        rotor_inertia=rotors,
        mass_scale=scale,
        urdf_xml=urdf_xml,
        **robot_model_args(scenario),
    )
