"""The rigid robot: Pinocchio dynamics of a URDF, in motor coordinates θ.

One motor per actuated joint (revolute: θ in rad, torque in N m; prismatic: θ in m, force in
N; mimic joints follow their joint, locked joints are fixed). Pinocchio works in relative joint
coordinates q. With ``drive = "joint"`` the motors are the joints, q = θ. With ``"absolute"``
(the belt-driven wafer handler) each revolute motor sets an absolute link angle: q_i = θ_i − θ_p,
p the nearest revolute motor towards the base (T = [[1, 0], [−1, 1]] for the two-motor arm), so

    M(θ) = Tᵀ M_q(Tθ) T + diag(J_rotor),   h(θ, θ̇) = Tᵀ h_q(Tθ, Tθ̇),   g(θ) = Tᵀ g_q(Tθ).

Rotor inertias (kg m²; kg for a prismatic motor's moving part) are added here, never as
Pinocchio armature (which would act on relative q2).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import pinocchio as pin

from ddrobot.errors import InputError
from ddrobot.kinematics import MID_STROKE_RADIUS, RadialArm
from ddrobot.payload import Payload, replace_link_inertia
from ddrobot.urdf_io import BUNDLED_URDF, find_link, link_inertial, parse_urdf, read_urdf_text

__all__ = ["COEFFICIENT_NAMES", "TABLE_I_ROTOR_INERTIA", "Drive", "ModelSpec", "RobotModel"]

TABLE_I_ROTOR_INERTIA = (1.34e-3, 1.74e-3)  # kg m², motor 1 and motor 2 rotor + hub

COEFFICIENT_NAMES = (
    "M11", "M12", "M21", "M22", "D111", "D122", "D112", "D211", "D222", "D212",
)  # fmt: skip

Drive = Literal["absolute", "joint", "relative"]
DRIVES = ("absolute", "joint")  # "relative" is accepted as the older name of "joint"
JOINT_KINDS = {"revolute": ("rad", "N m"), "prismatic": ("m", "N")}  # position and effort units
WIDE_LIMIT = 1e6  # rad: a continuous joint is loaded as a revolute one with limits this wide


def _absolute_map(pm: pin.Model, kinds: tuple[str, ...]) -> np.ndarray:
    """T with q = T θ for motors that set absolute angles: a revolute motor's joint angle is its
    motor angle less that of the nearest revolute motor towards the base; prismatic axes are
    their own coordinate."""
    n = pm.nv
    t = np.eye(n)
    for j in range(1, pm.njoints):
        i = pm.joints[j].idx_v
        if pm.joints[j].nv != 1 or i < 0 or kinds[i] != "revolute":
            continue
        k = pm.parents[j]
        while k > 0 and (pm.joints[k].nv != 1 or kinds[pm.joints[k].idx_v] != "revolute"):
            k = pm.parents[k]
        if k > 0:
            t[i, pm.joints[k].idx_v] = -1.0
    return t


def prepare_urdf(xml: str, locked: tuple[str, ...] = ()) -> str:
    """The URDF text Pinocchio loads: ``locked`` joints made fixed (at zero), continuous joints
    made revolute with limits ±WIDE_LIMIT (one coordinate per joint, as the kernels need)."""
    if not locked and "continuous" not in xml:
        return xml
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as exc:
        raise InputError(f"urdf: malformed XML ({exc})") from None
    names = {j.get("name") for j in root.iter("joint") if j.find("parent") is not None}
    for name in locked:
        if name not in names:
            raise InputError(f"robot.locked_joints: the URDF has no joint {name!r}")
    changed = False
    for joint in root.iter("joint"):
        if joint.find("parent") is None:
            continue
        if joint.get("name") in locked:
            joint.set("type", "fixed")
            for child in ("mimic", "limit", "axis"):
                for elem in joint.findall(child):
                    joint.remove(elem)
            changed = True
        elif joint.get("type") == "continuous":
            joint.set("type", "revolute")
            limit = joint.find("limit")
            if limit is None:
                limit = ET.SubElement(joint, "limit", {"effort": "0", "velocity": "0"})
            limit.set("lower", str(-WIDE_LIMIT))
            limit.set("upper", str(WIDE_LIMIT))
            changed = True
    return ET.tostring(root, encoding="unicode") if changed else xml


@dataclass(frozen=True)
class ModelSpec:
    """Everything needed to rebuild a RobotModel in another process (plain data, picklable)."""

    urdf_xml: str
    urdf_path: str
    payload: Payload | None
    rotor_inertia: tuple[float, ...]
    drive: Drive
    tool_frame: str
    mass_scale: float
    package_dirs: tuple[str, ...]
    part: str = "all"  # "all", or one side of a distal spring: "proximal" or "distal"
    distal_fraction: float = 1.0  # share of the tool's own body beyond a distal spring
    locked_joints: tuple[str, ...] = ()  # joints held fixed (a gripper's fingers)


class RobotModel:
    """Rigid-body dynamics and kinematics of a fixed-base URDF robot in motor coordinates.

    Build with :meth:`from_urdf`. The Pinocchio model is treated as immutable; a private
    ``pin.Data`` is scratch space only. Angles in rad, torques in N m, inertias in kg m².

    Examples
    --------
    >>> import numpy as np
    >>> robot = RobotModel.from_urdf()  # the bundled wafer handler
    >>> robot.nq, robot.spec.drive, robot.spec.tool_frame
    (2, 'absolute', 'wafer')
    >>> M = robot.mass_matrix(np.array([0.3, -0.3]))
    >>> M.shape, bool(np.allclose(M, M.T)), bool(np.all(np.linalg.eigvalsh(M) > 0))
    ((2, 2), True, True)
    """

    def __init__(self, spec: ModelSpec) -> None:
        self.spec = spec
        xml = prepare_urdf(spec.urdf_xml, spec.locked_joints)
        root = parse_urdf(xml, spec.urdf_path)
        try:
            model = pin.buildModelFromXML(xml, mimic=True)
        except (RuntimeError, ValueError) as exc:
            raise InputError(f"{spec.urdf_path}: Pinocchio cannot load it ({exc})") from None
        if model.nq != model.nv:
            raise InputError(f"{spec.urdf_path}: joints with nq != nv are not supported")
        if not model.existFrame(spec.tool_frame):
            raise InputError(f"robot.tool_frame: the URDF has no frame {spec.tool_frame!r}")
        self.nq = model.nq
        self.joint_kinds, self.motor_names = _motors(model)
        if spec.mass_scale != 1.0 or spec.payload is not None or spec.part != "all":
            tool_link = find_link(root, spec.tool_frame)
            original = link_inertial(tool_link)
            replace_link_inertia(model, spec.tool_frame, original, None)
            beyond = _subtree(model, model.frames[model.getFrameId(spec.tool_frame)].parentJoint)
            for j in range(1, model.njoints):
                scale = spec.mass_scale * _share(spec.part, spec.distal_fraction, j in beyond)
                body = model.inertias[j]
                model.inertias[j] = pin.Inertia(scale * body.mass, body.lever, scale * body.inertia)
            carried = spec.payload.as_inertial() if spec.payload is not None else original
            if spec.part != "proximal":  # the payload is beyond a distal spring
                replace_link_inertia(model, spec.tool_frame, None, carried)
        self.pin_model = model
        self._data = model.createData()
        self._tool_id = model.getFrameId(spec.tool_frame)
        if len(spec.rotor_inertia) != self.nq:
            raise InputError(
                f"robot.rotor_inertia: {list(spec.rotor_inertia)} has {len(spec.rotor_inertia)} "
                f"values; the robot has {self.nq} motors"
            )
        if any(j < 0 or not np.isfinite(j) for j in spec.rotor_inertia):
            raise InputError(f"robot.rotor_inertia: {list(spec.rotor_inertia)} must be ≥ 0 kg m²")
        self.rotor_inertia = np.array(spec.rotor_inertia, dtype=float)
        self.T = _absolute_map(model, self.joint_kinds) if spec.drive == "absolute" else np.eye(self.nq)
        self._rotor = np.diag(self.rotor_inertia)
        self._has_rotor = bool(np.any(self.rotor_inertia))
        self._lower = np.tril_indices(self.nq, -1)
        revolute = [i for i, kind in enumerate(self.joint_kinds) if kind == "revolute"]
        prismatic = [i for i, kind in enumerate(self.joint_kinds) if kind == "prismatic"]
        radial = spec.drive == "absolute" and len(revolute) == 2 and len(prismatic) <= 1
        self.arm_motors = tuple(revolute) if radial else ()
        self.lift_motor = prismatic[0] if radial and prismatic else None
        self._arm = self._radial_arm() if radial else None

    # ----------------------------------------------------------------- construction
    @classmethod
    def from_urdf(
        cls,
        path: str | os.PathLike[str] | None = None,
        *,
        payload: Payload | None = None,
        rotor_inertia: tuple[float, ...] | list[float] | None = None,
        drive: Drive | None = None,
        tool_frame: str | None = None,
        mass_scale: float = 1.0,
        package_dirs: tuple[str, ...] | list[str] = (),
        urdf_xml: str | None = None,
        locked_joints: tuple[str, ...] | list[str] = (),
    ) -> RobotModel:
        """Load a fixed-base URDF of revolute, continuous and prismatic (and mimic) joints.

        Parameters
        ----------
        path : path, optional
            URDF file; default the bundled wafer handler.
        payload : Payload, optional
            Replaces the inertial of the tool link (default: the URDF's own).
        rotor_inertia : sequence of float, optional
            Rotor inertia per motor, kg m², added in motor coordinates. Default: Table I for a
            belt-driven two-motor arm (the wafer handler and its payload variants), else zeros.
        drive : {"absolute", "joint"}, optional
            "absolute": each revolute motor sets an absolute link angle (belt drive, θ = cumulative
            q); "joint" (or "relative"): the motors are Pinocchio's joints. Default: "absolute" for
            a URDF with a mimic joint that is not locked (the belt-coupled wafer handler), else
            "joint".
        tool_frame : str, optional
            Frame whose position is the wafer; default "wafer" if present, else the last body
            frame of the kinematic tree.
        mass_scale : float
            Factor on every link mass and inertia except the payload's (a deliberately wrong
            controller model uses e.g. 0.85).
        package_dirs : sequence of str
            Accepted for API symmetry with Pinocchio; meshes are not needed for dynamics.
        urdf_xml : str, optional
            The URDF text itself (``path`` then only names it): workers on other machines
            rebuild models from text, never from a pickled mimic model (docs/model.md).
        locked_joints : sequence of str
            Joints held fixed at zero (a gripper's fingers); they have no motor.
        """
        if urdf_xml is None:
            xml, p = read_urdf_text(path)
        else:
            xml, p = urdf_xml, Path(path) if path is not None else BUNDLED_URDF
        locked = tuple(str(j) for j in locked_joints)
        root = _parsed(prepare_urdf(xml, locked), str(p))
        joints = [j for j in root.iter("joint") if j.find("parent") is not None]
        has_mimic = any(j.find("mimic") is not None for j in joints)
        drive = drive or ("absolute" if has_mimic else "joint")
        if drive == "relative":
            drive = "joint"
        if drive not in DRIVES:
            raise InputError(f"robot.drive: {drive!r} is not allowed; use one of {', '.join(DRIVES)}")
        if tool_frame is None:
            tool_frame = _default_tool_frame(root)
        if not (np.isfinite(mass_scale) and mass_scale > 0):
            raise InputError(f"mass_scale: {mass_scale!r} is not allowed; it must be > 0")
        if rotor_inertia is None:
            kinds = [j.get("type") for j in joints if j.get("type") != "fixed" and j.find("mimic") is None]
            wafer_handler = drive == "absolute" and kinds == ["revolute"] * len(TABLE_I_ROTOR_INERTIA)
            rotor_inertia = TABLE_I_ROTOR_INERTIA if wafer_handler else (0.0,) * len(kinds)
        return cls.from_spec(ModelSpec(
            urdf_xml=xml,
            urdf_path=str(p),
            payload=payload,
            rotor_inertia=tuple(float(j) for j in rotor_inertia),
            drive=drive,
            tool_frame=tool_frame,
            mass_scale=float(mass_scale),
            package_dirs=tuple(str(d) for d in package_dirs),
            locked_joints=locked,
        ))

    @classmethod
    def from_spec(cls, spec: ModelSpec) -> RobotModel:
        """The model of a spec, shared with earlier requests for the same spec in this process.

        A RobotModel is immutable (its ``pin.Data`` is scratch space), so the runs of a sweep that
        share an arm share one model instead of parsing the URDF again for every run.
        """
        return _cached_model(spec)

    def without_rotors(self) -> RobotModel:
        """The same arm with zero rotor inertia: the link side of a flexible drive."""
        return RobotModel.from_spec(dataclasses.replace(self.spec, rotor_inertia=(0.0,) * self.nq))

    def part(self, part: str, distal_fraction: float) -> RobotModel:
        """One side of a spring beyond the arm (the ``distal`` reading of the interfering mode).

        ``"distal"``: the payload and ``distal_fraction`` of the own bodies of the tool's joint and
        the joints beyond it, no rotors; ``"proximal"``: everything else, rotors included. Mass
        matrices add over bodies, so the two sides' M(θ) add up to this model's.
        """
        if part not in ("proximal", "distal"):
            raise InputError(f"part: {part!r} is not allowed; 'proximal' or 'distal'")
        if not 0.0 < distal_fraction <= 1.0:
            raise InputError(f"plant.flex.distal_fraction: {distal_fraction!r} is not allowed; > 0 and ≤ 1")
        rotors = self.spec.rotor_inertia if part == "proximal" else (0.0,) * self.nq
        return RobotModel.from_spec(dataclasses.replace(
            self.spec, part=part, distal_fraction=float(distal_fraction), rotor_inertia=rotors
        ))  # fmt: skip

    def _radial_arm(self) -> RadialArm:
        model = self.pin_model
        joint = {model.joints[j].idx_v: j for j in range(1, model.njoints) if model.joints[j].nv == 1}
        elbow = joint[self.arm_motors[1]]
        wrist = next(j for j in range(1, model.njoints) if model.parents[j] == elbow)
        lengths = [float(np.linalg.norm(model.jointPlacements[j].translation[:2])) for j in (elbow, wrist)]
        tool = model.frames[self._tool_id]
        l3 = float(np.linalg.norm(tool.placement.translation[:2]))
        return RadialArm(lengths[0], lengths[1], l3)

    # ----------------------------------------------------------------- joints
    @property
    def units(self) -> tuple[str, ...]:
        """The unit of each motor coordinate: "rad" or "m"."""
        return tuple(JOINT_KINDS[kind][0] for kind in self.joint_kinds)

    def joint_limits(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Lower and upper position limits of the joints q (rad or m), their velocity limits (rad/s
        or m/s) and effort limits (N m or N), from the URDF (inf where it gives none)."""
        pm = self.pin_model
        lower, upper = np.array(pm.lowerPositionLimit), np.array(pm.upperPositionLimit)
        velocity, effort = np.array(pm.velocityLimit), np.array(pm.effortLimit)
        velocity[velocity <= 0] = np.inf
        effort[effort <= 0] = np.inf
        unset = (lower <= -WIDE_LIMIT) | (upper >= WIDE_LIMIT) | (lower == upper)  # 0 to 0: none given
        lower[unset], upper[unset] = -np.inf, np.inf
        return lower, upper, velocity, effort

    def neutral(self) -> np.ndarray:
        """The configuration where the drive is characterized (rad or m): mid-stroke (r = 0.45 m,
        direction 0) on the radial arm, Z at mid-travel; elsewhere the middle of each joint's
        range (0 for a joint without limits)."""
        lower, upper = self.joint_limits()[:2]
        bounded = np.isfinite(lower) & np.isfinite(upper)
        q = np.zeros(self.nq)
        q[bounded] = 0.5 * (lower[bounded] + upper[bounded])
        theta = np.linalg.solve(self.T, q)
        if self._arm is not None:
            theta[list(self.arm_motors)] = self._arm.inverse(MID_STROKE_RADIUS, 0.0)
        return theta

    # ----------------------------------------------------------------- dynamics
    def _symmetric(self, mq: np.ndarray) -> np.ndarray:
        """pin.crba fills the upper triangle only: mirror it."""
        if self.nq == 2:
            mq[1, 0] = mq[0, 1]
        else:
            mq[self._lower] = mq.T[self._lower]
        return mq

    def _q(self, theta: np.ndarray) -> np.ndarray:
        theta = np.asarray(theta, dtype=float)
        if theta.shape != (self.nq,):
            raise InputError(f"theta: shape {theta.shape} is not allowed; need ({self.nq},)")
        return self.T @ theta

    def mass_matrix(self, theta: np.ndarray) -> np.ndarray:
        """Inertia matrix M(θ) in motor coordinates, kg m², rotors included (symmetric)."""
        mq = self._symmetric(pin.crba(self.pin_model, self._data, self._q(theta)))
        return self.T.T @ mq @ self.T + self._rotor

    def dynamics(self, theta: np.ndarray, dtheta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """M(θ) (kg m²) and the non-linear torques h(θ, θ̇) + g(θ) (N m), in one pass.

        The plant's right-hand side calls this; no shape checks, for speed.
        """
        q = self.T @ theta
        mq = self._symmetric(pin.crba(self.pin_model, self._data, q))
        nle = pin.nonLinearEffects(self.pin_model, self._data, q, self.T @ dtheta)
        m = self.T.T @ mq @ self.T
        return (m + self._rotor if self._has_rotor else m), self.T.T @ nle

    def bias(self, theta: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
        """Coriolis and centripetal torques h(θ, θ̇), N m, without gravity."""
        q = self._q(theta)
        v = self.T @ np.asarray(dtheta, dtype=float)
        nle = pin.nonLinearEffects(self.pin_model, self._data, q, v)
        g = pin.computeGeneralizedGravity(self.pin_model, self._data, q)
        return self.T.T @ (nle - g)

    def gravity(self, theta: np.ndarray) -> np.ndarray:
        """Gravity torques g(θ), N m (zero for the horizontal wafer handler)."""
        return self.T.T @ pin.computeGeneralizedGravity(self.pin_model, self._data, self._q(theta))

    def inverse_dynamics(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray) -> np.ndarray:
        """Motor torques τ = M θ̈ + h + g, N m."""
        return self.mass_matrix(theta) @ ddtheta + self.bias(theta, dtheta) + self.gravity(theta)

    def forward_dynamics(self, theta: np.ndarray, dtheta: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Motor accelerations θ̈ = M⁻¹(τ − h − g), rad/s² (ABA refuses mimic joints)."""
        rhs = np.asarray(tau, dtype=float) - self.bias(theta, dtheta) - self.gravity(theta)
        return np.linalg.solve(self.mass_matrix(theta), rhs)

    def coefficients(self, theta: np.ndarray) -> dict[str, float]:
        """The ten terms of the paper's eqs. (8)–(9) at θ (kg m²).

        h_i = D_i11 θ̇1² + D_i22 θ̇2² + D_i12 θ̇1 θ̇2, so D_ijj = Γ_ijj and D_i12 = 2Γ_i12 with Γ the
        Christoffel symbols of M(θ); three bias evaluations at unit velocities give them exactly.
        """
        if self.nq != 2:
            raise InputError(f"coefficients: defined for two motors, the robot has {self.nq}")
        m = self.mass_matrix(theta)
        d11 = self.bias(theta, np.array([1.0, 0.0]))
        d22 = self.bias(theta, np.array([0.0, 1.0]))
        d12 = self.bias(theta, np.array([1.0, 1.0])) - d11 - d22
        values = (m[0, 0], m[0, 1], m[1, 0], m[1, 1], d11[0], d22[0], d12[0], d11[1], d22[1], d12[1])
        return {k: float(v) for k, v in zip(COEFFICIENT_NAMES, values, strict=True)}

    def total_mass(self) -> float:
        """Mass of all moving bodies, kg."""
        return float(sum(self.pin_model.inertias[j].mass for j in range(1, self.pin_model.njoints)))

    # ----------------------------------------------------------------- kinematics
    def tool_position(self, theta: np.ndarray) -> np.ndarray:
        """Position (x, y, z) of the tool frame in the base frame, m."""
        pin.framesForwardKinematics(self.pin_model, self._data, self._q(theta))
        return self._data.oMf[self._tool_id].translation.copy()

    def wafer_position(self, theta: np.ndarray) -> np.ndarray:
        """Wafer centre (x, y) in the base frame, m."""
        return self.tool_position(theta)[:2]

    def jacobian(self, theta: np.ndarray) -> np.ndarray:
        """d(wafer x, y)/dθ, m/rad, shape (2, nq)."""
        jq = pin.computeFrameJacobian(
            self.pin_model, self._data, self._q(theta), self._tool_id, pin.LOCAL_WORLD_ALIGNED
        )
        return jq[:2] @ self.T

    @property
    def is_radial_arm(self) -> bool:
        """True for the belt-driven two-motor arm, which has radial kinematics."""
        return self._arm is not None

    @property
    def arm(self) -> RadialArm:
        """Radial-arm geometry (only for the belt-driven two-motor arm)."""
        if self._arm is None:
            raise InputError("robot: radial kinematics need the belt-driven two-motor arm")
        return self._arm

    def radial_position(self, theta: np.ndarray) -> tuple[float, float]:
        """Radial position r (m) and direction (rad, unwrapped) of the wafer."""
        self._q(theta)
        r, direction = self.arm.radial(np.asarray(theta, dtype=float)[list(self.arm_motors)])
        return float(r), float(direction)

    def inverse_kinematics(self, r: float, direction: float = 0.0, z: float | None = None) -> np.ndarray:
        """Motor angles θ (rad; the lift's position in m) on the robot's branch for radial position
        r (m) and direction (rad); the lift at ``z`` (m; default: as in :meth:`neutral`)."""
        theta = self.neutral()
        theta[list(self.arm_motors)] = self.arm.inverse(float(r), float(direction))
        if z is not None and self.lift_motor is not None:
            theta[self.lift_motor] = float(z)
        return theta


def _motors(pm: pin.Model) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The kind ("revolute" or "prismatic") and joint name of each motor coordinate (mimic joints
    follow another joint and have none)."""
    kinds: list[str] = [""] * pm.nv
    names: list[str] = [""] * pm.nv
    mimicking = set(pm.mimicking_joints)
    for j in range(1, pm.njoints):
        joint = pm.joints[j]
        if j in mimicking or joint.nv == 0:
            continue
        short = joint.shortname()
        kind = "prismatic" if "Prismatic" in short or short[-2:-1] == "P" else "revolute"
        if joint.nv != 1 or not ("Revolute" in short or "Prismatic" in short or short[-2:] in _SIMPLE):
            raise InputError(f"robot.urdf: joint {pm.names[j]!r} ({short}) is not supported; "
                             "revolute, continuous and prismatic joints only")  # fmt: skip
        kinds[joint.idx_v], names[joint.idx_v] = kind, pm.names[j]
    return tuple(kinds), tuple(names)


_SIMPLE = ("RX", "RY", "RZ", "PX", "PY", "PZ")


def _default_tool_frame(root: ET.Element) -> str:
    """"wafer" if the URDF has it, else the deepest link of its first branch (the arm's tip)."""
    names = [str(link.get("name")) for link in root.iter("link")]
    if "wafer" in names:
        return "wafer"
    children: dict[str, list[str]] = {}
    parent_of: dict[str, str] = {}
    for joint in root.iter("joint"):
        parent, child = joint.find("parent"), joint.find("child")
        if parent is None or child is None:
            continue
        children.setdefault(str(parent.get("link")), []).append(str(child.get("link")))
        parent_of[str(child.get("link"))] = str(parent.get("link"))
    roots = [n for n in names if n not in parent_of]
    best, best_depth = names[-1], -1
    stack = [(r, 0) for r in roots]
    while stack:
        link, depth = stack.pop()
        if depth > best_depth:
            best, best_depth = link, depth
        stack.extend((c, depth + 1) for c in reversed(children.get(link, [])))
    return best


def _subtree(pm: pin.Model, first: int) -> set[int]:
    """Joint ``first`` and every joint beyond it."""
    out = set()
    for j in range(first, pm.njoints):
        k = j
        while k > first:
            k = pm.parents[k]
        if k == first:
            out.add(j)
    return out


def _share(part: str, distal_fraction: float, beyond: bool) -> float:
    """The factor on a body's own inertia in one side of a distal split (1 for the whole arm)."""
    if part == "all":
        return 1.0
    distal = distal_fraction if beyond else 0.0
    return distal if part == "distal" else 1.0 - distal


@functools.lru_cache(maxsize=64)
def _cached_model(spec: ModelSpec) -> RobotModel:
    return RobotModel(spec)


@functools.lru_cache(maxsize=16)
def _parsed(xml: str, source: str) -> ET.Element:
    """parse_urdf, once per URDF text (from_urdf only reads the tree)."""
    return parse_urdf(xml, source)
