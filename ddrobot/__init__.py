"""ddrobot: model correction control of a direct-drive wafer-handling robot (Pinocchio)."""

from ddrobot.errors import InputError
from ddrobot.kinematics import RadialArm
from ddrobot.model import COEFFICIENT_NAMES, TABLE_I_ROTOR_INERTIA, RobotModel
from ddrobot.payload import Payload, write_payload_urdf
from ddrobot.urdf_io import BUNDLED_URDF

__all__ = [
    "BUNDLED_URDF",
    "COEFFICIENT_NAMES",
    "InputError",
    "Payload",
    "RadialArm",
    "RobotModel",
    "TABLE_I_ROTOR_INERTIA",
    "write_payload_urdf",
]
