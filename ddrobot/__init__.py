"""ddrobot: model correction control of a direct-drive wafer-handling robot (Pinocchio)."""

import os

# ddrobot's linear algebra is on small matrices (the analysis's loop of a 6-motor arm is about
# 100 × 100), where OpenBLAS's threads on a busy machine cost more than they give: `ddrobot analyze
# experiments/ur5_joint_move.toml --quick` took 27.6 s with one thread, 44.7 s with two, on 2 cores.
# Parallelism comes from worker processes. Set before numpy loads; a value already set wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# LLVM at -O2 instead of numba's -O3 for the loop's kernels: the first compile took 19.7 s against
# 24.5 s, the paper run 34.0 against 33.5 ms (best of 9; equal within this machine's noise).
# Read when numba is first imported: a value already set, or numba imported before ddrobot, wins.
os.environ.setdefault("NUMBA_OPT", "2")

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
