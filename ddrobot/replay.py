"""``ddrobot replay LOG --out DIR``: the velocity estimators (and optionally the motion controller)
run offline on a logged encoder signal, e.g. a real drive's log or a ddrobot result folder.

Log format (CSV or Parquet, one row per servo tick, a regular period):

- ``t``: time, s (strictly increasing; the period sets the estimators' sampling rate);
- ``theta_encoder.m1``, ``theta_encoder.m2``, … (or ``theta.m1`` …): encoder angle per motor, rad;
- optional ``v.m1`` …: the unit-inertia acceleration the controller commanded, rad/s² (the
  observer's model input; without it, and without ``--controller``, it is taken as zero);
- optional ``theta_ref.m1``, ``dtheta_ref.m1``, ``ddtheta_ref.m1`` …: the reference (rad, rad/s,
  rad/s²) for ``--controller``; without them the scenario's trajectory is sampled at ``t``.

A result folder (``metrics.json`` + ``timeseries.parquet``) is accepted as a log, with its own
``scenario.toml`` unless ``--scenario`` is given: its logged estimates are reproduced exactly.
Output: ``DIR/replay.parquet`` (t, θ, every estimate, with ``--controller`` τ, v, d̂),
``DIR/replay.png`` and ``DIR/replay.json`` (what was read and how the estimates compare).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from controllers.velocity import ESTIMATES
from ddrobot import scenario as sc
from ddrobot.errors import InputError

__all__ = ["PERIOD_TOLERANCE", "ReplayLog", "read_log", "replay", "replay_to_folder"]

PERIOD_TOLERANCE = 0.01  # a sample period may differ from the median by 1 %
ANGLE_PREFIXES = ("theta_encoder", "theta")
ESTIMATE_NAMES = ESTIMATES  # the velocity estimates' names (controllers.velocity)


class ReplayLog:
    """A logged encoder signal: times t (N,) s, angles θ (N, n) rad, and optional columns."""

    def __init__(self, t: np.ndarray, theta: np.ndarray, frame: pd.DataFrame, source: str) -> None:
        self.t, self.theta, self.frame, self.source = t, theta, frame, source

    @property
    def period(self) -> float:
        """The sample period, s (median of the differences)."""
        return float(np.median(np.diff(self.t)))

    def columns(self, prefix: str) -> np.ndarray | None:
        """The per-motor columns ``prefix.m1`` … as (N, n), or None if any is missing."""
        names = [f"{prefix}.m{i + 1}" for i in range(self.theta.shape[1])]
        if not all(n in self.frame.columns for n in names):
            return None
        return self.frame[names].to_numpy(dtype=float)


def _read_table(path: Path) -> pd.DataFrame:
    try:
        if path.suffix.lower() == ".csv":
            return pd.read_csv(path)
        if path.suffix.lower() in (".parquet", ".pq"):
            return pd.read_parquet(path)
    except (OSError, ValueError) as exc:
        raise InputError(f"LOG: {str(path)!r} cannot be read ({exc})") from None
    raise InputError(f"LOG: {str(path)!r} is not allowed; a .csv or .parquet file, or a result folder")


def read_log(path: str | Path) -> ReplayLog:
    """Read and check a log (module docstring); InputError names what is wrong."""
    from ddrobot.results import is_result

    p = Path(path)
    if p.is_dir():
        if not is_result(p):
            raise InputError(f"LOG: {str(p)!r} is a folder but not a ddrobot result (no metrics.json)")
        p = p / "timeseries.parquet"
    elif not p.is_file():
        raise InputError(f"LOG: {str(p)!r} does not exist")
    frame = _read_table(p)
    time_col = "t" if "t" in frame.columns else "time" if "time" in frame.columns else None
    if time_col is None:
        raise InputError(f"LOG: {str(p)!r} has no time column 't' (s)")
    for prefix in ANGLE_PREFIXES:
        motors = [c for c in frame.columns if c.startswith(f"{prefix}.m") and c[len(prefix) + 2 :].isdigit()]
        names = sorted(motors, key=lambda c: int(c.rsplit(".m", 1)[1]))
        if names:
            break
    else:
        raise InputError(f"LOG: {str(p)!r} has no angle columns 'theta_encoder.m1', .m2 (rad)")
    expected = [f"{prefix}.m{i + 1}" for i in range(len(names))]
    if names != expected:
        raise InputError(f"LOG: angle columns {names} are not allowed; number them {expected}")
    try:
        t = frame[time_col].to_numpy(dtype=float)
        theta = frame[names].to_numpy(dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"LOG: the columns {[time_col, *names]} must be numbers") from None
    if len(t) < 3:
        raise InputError(f"LOG: {len(t)} samples are not allowed; at least 3")
    bad = ~np.isfinite(np.column_stack([t, theta]))
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise InputError(f"LOG: {[time_col, *names][col]} is not a finite number at row {row + 1}")
    dt = np.diff(t)
    if np.any(dt <= 0):
        row = int(np.argmax(dt <= 0)) + 2
        raise InputError(f"LOG: {time_col} must increase strictly; it does not at row {row}")
    period = float(np.median(dt))
    worst = float(np.max(np.abs(dt - period)) / period)
    if worst > PERIOD_TOLERANCE:
        raise InputError(
            f"LOG: sample period {period:.6g} s is irregular by {100 * worst:.3g} % (allowed ≤ "
            f"{100 * PERIOD_TOLERANCE:g} %): a servo log has one row per tick"
        )
    return ReplayLog(t, theta, frame, str(p))


def _scenario_for(log_path: Path, scenario_file: str | None, overrides: list[str], period: float) -> dict:
    from ddrobot.results import is_result, read_scenario

    if scenario_file is None and log_path.is_dir() and is_result(log_path):
        base = read_scenario(log_path)
    else:
        base = sc.load(scenario_file)
    rate = 1.0 / period
    scenario = sc.resolve(base, overrides)
    if abs(scenario["controller"]["rate_hz"] - rate) > PERIOD_TOLERANCE * rate:
        scenario = sc.resolve(scenario, {"controller.rate_hz": rate})  # the log's rate wins
    return scenario


def replay(
    log: ReplayLog, scenario: dict[str, Any], *, controller: bool = False
) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Run the scenario's estimators (and, with ``controller``, its motion controller) on the log.

    Returns the replayed time series and a summary (plain data).
    """
    from ddrobot.simulation import build_feedforward, build_robot, build_servo

    n = log.theta.shape[1]
    model = build_robot(scenario, controller=True)
    if model.nq != n:
        raise InputError(
            f"LOG: {log.source} has {n} encoder columns; the scenario's robot has {model.nq} motors "
            f"({', '.join(model.motor_names)})"
        )
    servo = build_servo(scenario, model)
    columns: dict[str, np.ndarray] = {"t": log.t}
    columns.update({f"theta_encoder.m{i + 1}": log.theta[:, i] for i in range(n)})
    summary: dict[str, Any] = {
        "source": log.source, "samples": len(log.t), "period_s": log.period,
        "rate_hz": scenario["controller"]["rate_hz"], "feedback": scenario["controller"]["feedback"],
        "controller": controller,
    }  # fmt: skip
    if controller:
        ref = [log.columns(p) for p in ("theta_ref", "dtheta_ref", "ddtheta_ref")]
        if any(r is None for r in ref):
            from ddrobot.moves import build_robot_move

            move = build_robot_move(scenario["trajectory"])
            sampled = move.sample(log.t - log.t[0], build_robot(scenario, controller=False))
            ref = [sampled.theta, sampled.dtheta, sampled.ddtheta]
            summary["reference"] = "the scenario's trajectory, sampled at t - t[0]"
        else:
            summary["reference"] = "logged theta_ref, dtheta_ref, ddtheta_ref"
        feedforward = build_feedforward(scenario, servo.motion.dynamics)
        if feedforward.active:  # the rotor reference the servo tracks
            ref = list(feedforward.rotor_reference(*ref, log.period))
            summary["reference"] += ", with the scenario's compliance feedforward"
        out = servo.run(log.theta, *ref)
        estimates = out.velocity
        for name, values in (("tau", out.tau), ("v", out.v), ("d_hat", out.d_hat)):
            columns.update({f"{name}.m{i + 1}": values[:, i] for i in range(n)})
    else:
        v = log.columns("v")
        lag = 1 + servo.delay_samples  # the v of the torque that acted over the last period
        summary["model_input"] = (
            "logged v of the previous tick" if lag == 1 else f"logged v of {lag} ticks earlier (the delay)"
        ) if v is not None else "zero (no v columns)"  # fmt: skip
        if v is None:
            v_prev = np.zeros_like(log.theta)
        else:
            v_prev = np.vstack([np.zeros((min(lag, len(v)), n)), v[:-lag]])
        estimates = servo.estimator.run(log.theta, v_prev)
    for name in ESTIMATE_NAMES:
        values = getattr(estimates, name)
        columns.update({f"velocity_{name}.m{i + 1}": values[:, i] for i in range(n)})
    frame = pd.DataFrame(columns)
    logged = {name: log.columns(f"velocity_{name}") for name in ESTIMATE_NAMES}
    summary["max_difference_to_logged"] = {
        name: float(np.nanmax(np.abs(getattr(estimates, name) - values)))
        for name, values in logged.items()
        if values is not None and np.isfinite(values).all()
    }
    return frame, summary


def _plot(frame: pd.DataFrame, n: int, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(n, 1, figsize=(10, 3.2 * n), sharex=True, squeeze=False)
    styles = {"raw": ("0.6", 0.6), "filtered": ("tab:blue", 1.2), "observed": ("tab:green", 1.2),
              "synthetic": ("tab:red", 1.6), "notch": ("tab:purple", 1.0)}  # fmt: skip
    for i, ax in enumerate(axes[:, 0]):
        for name, (color, width) in styles.items():
            column = f"velocity_{name}.m{i + 1}"
            if frame[column].notna().all():
                ax.plot(frame["t"], frame[column], color=color, lw=width, label=name)
        ax.set_ylabel(f"motor {i + 1} velocity [rad/s]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(ncol=5, fontsize=8)
    axes[0, 0].set_title("velocity estimates replayed on the logged encoder angle")
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)


def replay_to_folder(
    log_path: str | Path,
    out: str | Path,
    *,
    scenario_file: str | None = None,
    overrides: list[str] | tuple[str, ...] = (),
    controller: bool = False,
) -> dict[str, Any]:
    """Replay a log (CSV, Parquet or result folder) into ``out``: replay.parquet, replay.png and
    replay.json, each written atomically. The scenario is ``scenario_file`` (default: the result
    folder's own, or the paper's) with ``overrides`` (``KEY=VALUE``); the log's rate wins.

    Returns the summary written to replay.json.
    """
    from ddrobot.atomic import atomic_write, atomic_write_text, check_folder, writing

    log = read_log(log_path)
    scenario = _scenario_for(Path(log_path), scenario_file, list(overrides), log.period)
    check_folder(out)
    frame, summary = replay(log, scenario, controller=controller)
    folder = Path(out)
    with writing(folder):
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write(folder / "replay.parquet", lambda p: frame.to_parquet(p, index=False))
        atomic_write(folder / "replay.png", lambda p: _plot(frame, log.theta.shape[1], p))
        atomic_write_text(folder / "replay.json", json.dumps(summary, indent=2))
    return summary
