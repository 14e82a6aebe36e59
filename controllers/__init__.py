"""Model correction control of a direct-drive robot: observer, corrector filter, motion controller.

Pure numpy/scipy, independent of any robot model: the motion controller takes any object with
``mass_matrix(theta)`` and ``bias(theta, dtheta)``. SI units and radians throughout. Every block is
an immutable parameter object (``.discrete`` holds its discrete coefficients) with a separate
mutable state: ``state = block.reset(...)``, ``y = block.step(state, ...)``, ``Y = block.run(...)``.
"""

from .discretize import DiscreteSystem, LTIState, bilinear, bilinear_tf, connect
from .dob import DisturbanceObserver
from .feedforward import ComplianceFeedforward
from .filters import LowPassFilter, NotchFilter, NumericalDerivative
from .motion import Dynamics, Gains, MotionController, MotionOutput, MotionState
from .observer import ObserverOutput, StateObserver
from .servo import ControlOutput, ServoController, ServoState
from .velocity import FEEDBACK_VARIANTS, VelocityEstimates, VelocityEstimator

__all__ = [
    "FEEDBACK_VARIANTS",
    "ComplianceFeedforward",
    "ControlOutput",
    "DiscreteSystem",
    "DisturbanceObserver",
    "Dynamics",
    "Gains",
    "LTIState",
    "LowPassFilter",
    "MotionController",
    "MotionOutput",
    "MotionState",
    "NotchFilter",
    "NumericalDerivative",
    "ObserverOutput",
    "ServoController",
    "ServoState",
    "StateObserver",
    "VelocityEstimates",
    "VelocityEstimator",
    "bilinear",
    "bilinear_tf",
    "connect",
]
