"""A robot's dynamic summary at one configuration (``ddrobot info``)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ddrobot.kinematics import MID_STROKE_RADIUS
from ddrobot.model import COEFFICIENT_NAMES, RobotModel
from ddrobot.urdf_io import find_link, link_inertial, parse_urdf

__all__ = ["default_theta", "format_summary", "model_summary"]


def default_theta(model: RobotModel) -> np.ndarray:
    """θ at r = 0.45 m, direction 0 for the radial arm; the neutral configuration (mid-range of
    every joint) for other robots (rad; m on a prismatic axis)."""
    if model.is_radial_arm:
        return model.inverse_kinematics(MID_STROKE_RADIUS, 0.0)
    return model.neutral()


def payload_of(model: RobotModel) -> dict[str, float]:
    """Mass (kg) and vertical CG inertia (kg m²) carried by the tool link."""
    if model.spec.payload is not None:
        return {"mass": float(model.spec.payload.mass), "inertia": float(model.spec.payload.tensor[2, 2])}
    root = parse_urdf(model.spec.urdf_xml, model.spec.urdf_path)
    inertial = link_inertial(find_link(root, model.spec.tool_frame))
    if inertial is None:
        return {"mass": 0.0, "inertia": 0.0}
    tensor = inertial.rotation @ inertial.tensor @ inertial.rotation.T
    return {"mass": inertial.mass, "inertia": float(tensor[2, 2])}


def model_summary(model: RobotModel, theta: np.ndarray | None = None) -> dict[str, Any]:
    """Plain-data summary: mass matrix, eq. (8)–(9) coefficients, wafer position, payload."""
    theta = default_theta(model) if theta is None else np.asarray(theta, dtype=float)
    radial = model.is_radial_arm
    r, direction = model.radial_position(theta) if radial else (None, None)
    return {
        "urdf": model.spec.urdf_path,
        "nq": model.nq,
        "drive": model.spec.drive,
        "theta": theta.tolist(),
        "mass_matrix": model.mass_matrix(theta).tolist(),
        "coefficients": model.coefficients(theta) if model.nq == 2 else None,
        "wafer_position": model.wafer_position(theta).tolist(),
        "tool_frame": model.spec.tool_frame,
        "tool_position": model.tool_position(theta).tolist(),
        "motors": [
            {"joint": name, "kind": kind, "unit": unit, "lower": _finite(lo), "upper": _finite(hi),
             "velocity_limit": _finite(v), "effort_limit": _finite(e)}
            for name, kind, unit, lo, hi, v, e in zip(
                model.motor_names, model.joint_kinds, model.units, *model.joint_limits(), strict=True
            )
        ],  # fmt: skip
        "gravity": model.gravity(theta).tolist(),
        "radial_position": r,
        "direction": direction,
        "total_mass": model.total_mass(),
        "payload": payload_of(model),
        "rotor_inertia": model.rotor_inertia.tolist(),
    }


def _finite(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


def _text(value: float | None) -> str:
    return "none" if value is None else f"{value:.4g}"


def format_summary(s: dict[str, Any]) -> str:
    """Human-readable text of :func:`model_summary`."""
    m = np.array(s["mass_matrix"])
    lines = [
        f"robot        {s['urdf']}",
        f"motors       {s['nq']} ({s['drive']} drive), rotor inertia {s['rotor_inertia']} kg m²",
        f"moving mass  {s['total_mass']:.4f} kg; payload {s['payload']['mass']:.4g} kg, "
        f"{s['payload']['inertia']:.4g} kg m²",
        f"theta        {np.array2string(np.array(s['theta']), precision=4)} rad",
        f"tool         {s['tool_frame']} at x, y, z = "
        + ", ".join(f"{v:.4f}" for v in s["tool_position"])
        + " m",
        "gravity      " + ", ".join(f"{v:.4g}" for v in s["gravity"]) + " (N m; N on a prismatic axis)",
    ]
    for i, m_ in enumerate(s["motors"]):
        unit = m_["unit"]
        lines.append(
            f"motor {i + 1:<6} {m_['joint']} ({m_['kind']}, {unit}): range {_text(m_['lower'])} to "
            f"{_text(m_['upper'])} {unit}, velocity {_text(m_['velocity_limit'])} {unit}/s, effort "
            f"{_text(m_['effort_limit'])} {'N' if unit == 'm' else 'N m'}"
        )
    if s["radial_position"] is not None:
        lines.append(f"radial       r = {s['radial_position']:.4f} m, direction {s['direction']:.4f} rad")
    lines.append("mass matrix M(θ) [kg m²]")
    lines += ["  " + "  ".join(f"{v: .6e}" for v in row) for row in m]
    if s["coefficients"] is not None:
        lines.append("eqs. (8)-(9) coefficients [kg m²]")
        c = s["coefficients"]
        lines += [
            "  " + "  ".join(f"{k:>4} {c[k]: .6e}" for k in COEFFICIENT_NAMES[i : i + 4])
            for i in range(0, len(COEFFICIENT_NAMES), 4)
        ]
    return "\n".join(lines)
