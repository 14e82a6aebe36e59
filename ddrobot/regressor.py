"""The rigid-body regressor in motor coordinates, with rotors and friction (docs/identification.md).

Pinocchio's joint-torque regressor ``pin.computeJointTorqueRegressor`` gives τ_q = Y_q(q, q̇, q̈) φ,
φ the ten inertial parameters of each body in its joint frame (m, m c_x, m c_y, m c_z, I_xx, I_xy,
I_yy, I_xz, I_yz, I_zz: inertia about the frame origin). It refuses mimic joints, so the regressor
is taken on the URDF loaded *without* them (every mimic joint its own coordinate) and mapped back:
q_full = G q + c (G holds the mimic multipliers) and, with the motors' map q = T θ,

    τ_θ = Tᵀ Gᵀ Y_full(G T θ + c, G T θ̇, G T θ̈) φ  +  diag(θ̈) J_rotor  +  diag(sign θ̇) F_c  +  diag(θ̇) b

(virtual work). The rotor inertias J (kg m²), Coulomb F_c (N m) and viscous b (N m s/rad)
friction per motor are the columns after the bodies'. Base parameters: :func:`base_parameters`
(QR with column pivoting on the regressor at random states).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ddrobot.errors import InputError
from ddrobot.model import RobotModel, prepare_urdf

__all__ = ["BODY_PARAMETERS", "BaseParameters", "MotorRegressor", "base_parameters"]

BODY_PARAMETERS = ("m", "mx", "my", "mz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")  # Pinocchio's order


class MotorRegressor:
    """τ_θ = Y(θ, θ̇, θ̈) p for a :class:`RobotModel`'s URDF, drive and locked joints.

    ``p`` = the bodies' inertial parameters (10 per moving body, :data:`BODY_PARAMETERS`), then the
    rotor inertia, Coulomb and viscous friction of each motor (3 n). Units: kg, kg m, kg m² (kg,
    N, N s/m on a prismatic axis); θ in rad (m), torques in N m (N).
    """

    def __init__(self, robot: RobotModel) -> None:
        self.robot = robot
        xml = prepare_urdf(robot.spec.urdf_xml, robot.spec.locked_joints)
        full = pin.buildModelFromXML(xml, mimic=False)
        self.full = full
        self._data = full.createData()
        n, nf = robot.nq, full.nv
        self.n = n
        g = np.zeros((nf, n))
        offset = np.zeros(nf)
        index = {full.names[j]: full.joints[j].idx_v for j in range(1, full.njoints)}
        for k, name in enumerate(robot.motor_names):
            g[index[name], k] = 1.0
        root = ET.fromstring(xml)
        for joint in root.iter("joint"):
            mimic = joint.find("mimic")
            if mimic is None or joint.get("name") not in index:
                continue
            leader = robot.motor_names.index(str(mimic.get("joint")))
            g[index[str(joint.get("name"))], leader] = float(mimic.get("multiplier", "1"))
            offset[index[str(joint.get("name"))]] = float(mimic.get("offset", "0"))
        self.G, self.offset = g, offset
        self.GT = g @ robot.T  # q_full = GT θ + offset
        self.bodies = tuple(full.names[j] for j in range(1, full.njoints))
        self.n_body = 10 * len(self.bodies)
        motors = robot.motor_names
        self.names = tuple(
            [f"{b}.{p}" for b in self.bodies for p in BODY_PARAMETERS]
            + [f"rotor_inertia.{m}" for m in motors]
            + [f"coulomb.{m}" for m in motors]
            + [f"viscous.{m}" for m in motors]
        )

    @property
    def size(self) -> int:
        """Number of parameters (columns)."""
        return self.n_body + 3 * self.n

    def parameters(
        self,
        robot: RobotModel | None = None,
        coulomb: np.ndarray | None = None,
        viscous: np.ndarray | None = None,
    ) -> np.ndarray:
        """The parameter vector of ``robot`` (default: this regressor's), with the given friction
        (N m, N m s/rad; default zero). Bodies are matched by joint name."""
        robot = robot or self.robot
        pm = robot.pin_model
        phi = np.concatenate([pm.inertias[pm.getJointId(b)].toDynamicParameters() for b in self.bodies])
        zero = np.zeros(self.n)
        return np.concatenate(
            [
                phi,
                robot.rotor_inertia,
                zero if coulomb is None else np.asarray(coulomb, dtype=float),
                zero if viscous is None else np.asarray(viscous, dtype=float),
            ]
        )

    def __call__(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray) -> np.ndarray:
        """Y stacked per sample: shape (N, n, size) for (N, n) arrays (N m per unit parameter)."""
        theta, dtheta, ddtheta = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (theta, dtheta, ddtheta))
        if theta.shape[1] != self.n:
            raise InputError(f"theta: {theta.shape[1]} motors; the robot has {self.n}")
        q = theta @ self.GT.T + self.offset
        v, a = dtheta @ self.GT.T, ddtheta @ self.GT.T
        out = np.zeros((len(theta), self.n, self.size))
        back = self.GT.T  # τ_θ = (G T)ᵀ τ_full
        for k in range(len(theta)):
            y = pin.computeJointTorqueRegressor(self.full, self._data, q[k], v[k], a[k])
            out[k, :, : self.n_body] = back @ y
        i = np.arange(self.n)
        out[:, i, self.n_body + i] = ddtheta
        out[:, i, self.n_body + self.n + i] = np.sign(dtheta)
        out[:, i, self.n_body + 2 * self.n + i] = dtheta
        return out

    def random_states(self, count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Random θ, θ̇, θ̈ (count, n) inside the joints' position limits (±π where none)."""
        rng = np.random.default_rng(seed)
        lower, upper = self.robot.joint_limits()[:2]
        lo = np.where(np.isfinite(lower), lower, -np.pi)
        hi = np.where(np.isfinite(upper), upper, np.pi)
        q = lo + (hi - lo) * rng.random((count, self.n))
        theta = q @ np.linalg.inv(self.robot.T).T
        return theta, rng.normal(size=(count, self.n)), rng.normal(size=(count, self.n))


@dataclass(frozen=True)
class BaseParameters:
    """A minimal set of parameter combinations the torques determine.

    ``independent``: the columns kept (in pivot order); ``beta``: p_base = p[independent] +
    beta @ p[dependent]; ``names``: each combination as text.
    """

    independent: np.ndarray
    dependent: np.ndarray
    beta: np.ndarray
    names: tuple[str, ...]
    size: int

    def of(self, p: np.ndarray) -> np.ndarray:
        """The base parameters of a full parameter vector."""
        return p[self.independent] + self.beta @ p[self.dependent]

    @property
    def matrix(self) -> np.ndarray:
        """K with p_base = K p, shape (r, size)."""
        k = np.zeros((len(self.independent), self.size))
        k[np.arange(len(self.independent)), self.independent] = 1.0
        k[:, self.dependent] += self.beta
        return k


def base_parameters(
    regressor: MotorRegressor,
    count: int = 400,
    seed: int = 0,
    tol: float = 1e-8,
) -> BaseParameters:
    """The base parameters by QR with column pivoting of Y at ``count`` random states (structural:
    what no trajectory can separate, e.g. a rotor's inertia from its link's on the wafer arm)."""
    y = regressor(*regressor.random_states(count, seed)).reshape(-1, regressor.size)
    scale = np.linalg.norm(y, axis=0)
    used = scale > tol * max(scale.max(), 1.0)  # columns that never act (e.g. gravity-free m z)
    cols = np.flatnonzero(used)
    ys = y[:, cols] / scale[cols]
    import scipy.linalg

    _, r, piv = scipy.linalg.qr(ys, mode="economic", pivoting=True)
    diag = np.abs(np.diag(r))
    rank = int(np.sum(diag > tol * diag[0]))
    ind, dep = np.sort(cols[piv[:rank]]), np.sort(cols[piv[rank:]])
    # y[:, dep] = y[:, ind] @ beta  (least squares: exact up to round-off)
    beta = np.linalg.lstsq(y[:, ind], y[:, dep], rcond=None)[0]
    beta[np.abs(beta) < 1e-10] = 0.0
    names = []
    for i, col in enumerate(ind):
        terms = [regressor.names[col]] + [
            f"{b:+.6g} {regressor.names[d]}" if abs(b - 1) > 1e-9 else f"+ {regressor.names[d]}"
            for b, d in zip(beta[i], dep, strict=True)
            if b != 0.0
        ]
        names.append(" ".join(terms))
    return BaseParameters(ind, dep, beta, tuple(names), regressor.size)
