"""Result folders (docs/results.md): metrics.json, timeseries.parquet, scenario.toml.

Every file is written to a temporary name and renamed; ``metrics.json`` (the file that marks a
folder as a result) is written last, so an interrupted run never leaves a folder that looks
complete.
"""

from __future__ import annotations

import json
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from ddrobot.atomic import atomic_write
from ddrobot.errors import InputError
from ddrobot.scenario import to_toml

if TYPE_CHECKING:
    from ddrobot.model import RobotModel

__all__ = [
    "SCHEMA",
    "Recording",
    "is_result",
    "read_metrics",
    "read_recording",
    "read_scenario",
    "read_timeseries",
    "write_json",
    "write_result",
]

SCHEMA = "ddrobot.result/1"
METRICS, TIMESERIES, SCENARIO = "metrics.json", "timeseries.parquet", "scenario.toml"


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(type(obj))


def write_json(path: Path, data: Any) -> None:
    """Atomic JSON write; NaN is never written (null instead, docs/results.md)."""
    text = json.dumps(data, indent=2, default=_json_default, allow_nan=False)
    atomic_write(path, lambda p: p.write_text(text + "\n"))


def write_result(
    out: str | os.PathLike[str], metrics: dict[str, Any], timeseries: pd.DataFrame, scenario: dict[str, Any]
) -> Path:
    """Write a result folder; metrics.json last."""
    folder = Path(out)
    (folder / METRICS).unlink(missing_ok=True)
    atomic_write(folder / TIMESERIES, lambda p: timeseries.to_parquet(p, index=False))
    atomic_write(folder / SCENARIO, lambda p: p.write_text(to_toml(scenario)))
    write_json(folder / METRICS, {"schema": SCHEMA, **metrics})
    return folder


def is_result(folder: str | os.PathLike[str]) -> bool:
    """True when ``folder`` holds a complete result."""
    p = Path(folder) / METRICS
    if not p.is_file():
        return False
    try:
        return json.loads(p.read_text()).get("schema") == SCHEMA
    except (json.JSONDecodeError, UnicodeDecodeError, AttributeError):
        return False


def read_metrics(folder: str | os.PathLike[str]) -> dict[str, Any]:
    """metrics.json of a result folder (InputError if the folder is not a result)."""
    if not is_result(folder):
        raise InputError(f"result: {str(folder)!r} is not a ddrobot result folder (no valid {METRICS})")
    return json.loads((Path(folder) / METRICS).read_text())


def read_timeseries(folder: str | os.PathLike[str]) -> pd.DataFrame:
    """timeseries.parquet of a result folder."""
    read_metrics(folder)
    p = Path(folder) / TIMESERIES
    if not p.is_file():
        raise InputError(f"result: {str(folder)!r} has no {TIMESERIES}")
    try:
        return pd.read_parquet(p)
    except Exception as exc:  # pyarrow's errors for a truncated or foreign file
        reason = type(exc).__name__
        raise InputError(f"result: {str(p)!r} is not a readable Parquet file ({reason})") from None


def read_scenario(folder: str | os.PathLike[str]) -> dict[str, Any]:
    """The resolved scenario saved with a result."""
    p = Path(folder) / SCENARIO
    if not p.is_file():
        raise InputError(f"result: {str(folder)!r} has no {SCENARIO}")
    try:
        return tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"result: {str(p)!r} is not valid TOML ({exc})") from None


# --------------------------------------------------------------------------- reading results for playback
_MOTOR_SIGNALS = ("theta_rotor", "theta_link")
_TOOL_COLUMNS = ("tool_x", "tool_y", "tool_z")
_TOOL_REF_COLUMNS = ("tool_ref_x", "tool_ref_y", "tool_ref_z")
_WAFER_COLUMNS = ("wafer_x", "wafer_y", "wafer_ref_x", "wafer_ref_y")


@dataclass(frozen=True)
class Recording:
    """One result folder read for playback (:mod:`ddrobot.playback`).

    Attributes
    ----------
    folder : Path
        The result folder.
    label : str
        Name of its robot in the viewer (the feedback variant, else the folder name).
    robot : RobotModel
        The robot of the result's scenario (kinematics and visuals come from its URDF).
    t : ndarray, shape (n,)
        Sample times, s (strictly increasing).
    theta_rotor, theta_link : ndarray, shape (n, nq)
        Rotor (encoder side) and link side positions in motor coordinates: rad, m on a
        prismatic motor.
    tool, tool_ref : ndarray, shape (n, 3)
        Actual and reference position of the tool frame in the base frame, m (the ``tool_*``
        columns; in results without them, forward kinematics of θ_link and θ_ref).
    wafer, wafer_ref : ndarray, shape (n, 2), or None
        Actual and reference wafer centre (x, y) in the base frame, m; None unless the result
        has the wafer columns (the radial wafer arm).
    """

    folder: Path
    label: str
    robot: RobotModel
    t: np.ndarray
    theta_rotor: np.ndarray
    theta_link: np.ndarray
    tool: np.ndarray
    tool_ref: np.ndarray
    wafer: np.ndarray | None = None
    wafer_ref: np.ndarray | None = None

    def rotor_at(self, times: np.ndarray) -> np.ndarray:
        """Rotor positions linearly interpolated at ``times`` (s), held beyond the record; (m, nq)."""
        return _interp(times, self.t, self.theta_rotor)

    def display_at(self, times: np.ndarray, exaggerate: float) -> np.ndarray:
        """Shown motor positions θ_rotor + K (θ_link − θ_rotor) at ``times`` (s); shape (m, nq)."""
        rotor = self.rotor_at(times)
        return rotor + exaggerate * (_interp(times, self.t, self.theta_link) - rotor)


def _interp(times: np.ndarray, t: np.ndarray, values: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(times, t, column) for column in values.T])


def _recorded_robot(scenario: dict[str, Any]) -> RobotModel:
    """The robot of a saved scenario (kinematics only: no payload, nominal masses).

    Older results name only ``robot.urdf``; an example robot whose saved path no longer exists
    (the result comes from another installation) is found again by its name.
    """
    from ddrobot.model import RobotModel
    from ddrobot.robots import robot_model_args

    table = scenario.get("robot")
    if not isinstance(table, dict) or not isinstance(table.get("urdf"), str):
        raise InputError("result: its scenario.toml has no robot.urdf")
    table = {"drive": "", "tool_frame": "", "locked_joints": [], "example": "", **table}
    urdf = table["urdf"]
    if table["example"] and not Path(urdf).is_file():
        from ddrobot.examples import example

        urdf = str(example(table["example"])[0])
    return RobotModel.from_urdf(urdf, **robot_model_args({"robot": table}))


def _tool_path(robot: RobotModel, theta: np.ndarray) -> np.ndarray:
    """Tool frame positions (m, base frame) at motor positions ``theta``; shape (n, 3)."""
    return np.array([robot.tool_position(th) for th in theta])


def read_recording(folder: str | os.PathLike[str]) -> Recording:
    """Read one result folder for playback.

    Any robot: one θ_rotor and θ_link column per motor, the tool path from the ``tool_*``
    columns and the wafer path where the result has it. Results written before the ``tool_*``
    columns existed get the tool path by forward kinematics of θ_link (actual) and θ_ref
    (reference; where θ_ref is missing too, the reference wafer path at the tool's height).

    Parameters
    ----------
    folder : path
        A result folder (metrics.json, timeseries.parquet, scenario.toml).

    Raises
    ------
    InputError
        The folder is not a result, a file or a time-series column is missing, or the samples
        are not finite at increasing times.
    """
    path = Path(folder)
    metrics = read_metrics(path)
    frame = read_timeseries(path)
    robot = _recorded_robot(read_scenario(path))
    nq = robot.nq
    motors = [f"{signal}.m{i + 1}" for signal in _MOTOR_SIGNALS for i in range(nq)]
    references = [f"theta_ref.m{i + 1}" for i in range(nq)]
    columns = set(frame.columns)
    has_wafer = all(c in columns for c in _WAFER_COLUMNS)
    wanted = ["t", *motors]
    if has_wafer:
        wanted += _WAFER_COLUMNS
    if all(c in columns for c in _TOOL_COLUMNS):
        wanted += _TOOL_COLUMNS
    if all(c in columns for c in _TOOL_REF_COLUMNS):
        wanted += _TOOL_REF_COLUMNS
    elif all(c in columns for c in references):
        wanted += references
    elif not has_wafer:
        wanted += _TOOL_REF_COLUMNS  # reported missing below
    missing = [c for c in wanted if c not in columns]
    if missing:
        raise InputError(f"result: {str(path)!r} has no time series {', '.join(missing)}")
    try:
        data = frame[wanted].to_numpy(dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"result: {str(path)!r}: the time series holds values that aren't numbers") from None
    t = data[:, 0]
    if len(t) < 2 or not np.all(np.isfinite(data)) or np.any(np.diff(t) <= 0):
        raise InputError(
            f"result: {str(path)!r}: the time series needs ≥ 2 finite samples at increasing times"
        )
    col = {name: data[:, i] for i, name in enumerate(wanted)}

    def stack(names: list[str] | tuple[str, ...]) -> np.ndarray:
        return np.column_stack([col[name] for name in names])

    theta_link = stack(motors[nq:])
    tool = stack(_TOOL_COLUMNS) if _TOOL_COLUMNS[0] in col else _tool_path(robot, theta_link)
    if _TOOL_REF_COLUMNS[0] in col:
        tool_ref = stack(_TOOL_REF_COLUMNS)
    elif references[0] in col:
        tool_ref = _tool_path(robot, stack(references))
    else:
        tool_ref = np.column_stack([stack(_WAFER_COLUMNS[2:]), tool[:, 2]])
    return Recording(
        folder=path,
        label=str(metrics.get("feedback") or path.name),
        robot=robot,
        t=t,
        theta_rotor=stack(motors[:nq]),
        theta_link=theta_link,
        tool=tool,
        tool_ref=tool_ref,
        wafer=stack(_WAFER_COLUMNS[:2]) if has_wafer else None,
        wafer_ref=stack(_WAFER_COLUMNS[2:]) if has_wafer else None,
    )
