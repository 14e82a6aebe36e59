"""The paper's figures from result folders (matplotlib, Agg backend, PNG)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from ddrobot.metrics import MOVE_AND_SETTLE_BAND_M, SETTLE_BAND_M  # noqa: E402
from ddrobot.results import read_metrics, read_timeseries  # noqa: E402

__all__ = [
    "load_figure",
    "tracking_figure",
    "velocity_figure",
    "wafer_error_figure",
    "wafer_tracking_figure",
    "write_figures",
]

# The paper's line styles: raw hairline, filtered dashed, observed dotted, synthetic bold.
VELOCITY_STYLES = {
    "velocity_raw": dict(color="0.6", lw=0.5, label="raw (numerical derivative)"),
    "velocity_filtered": dict(color="tab:blue", lw=1.2, ls="--", label="low-pass filtered"),
    "velocity_observed": dict(color="tab:green", lw=1.5, ls=":", label="observed"),
    "velocity_synthetic": dict(color="tab:red", lw=2.2, label="synthetic (model correction)"),
    "dtheta_rotor": dict(color="k", lw=0.8, label="true rotor velocity"),
}
VARIANT_COLOURS = {
    "model-correction": "tab:red", "conventional": "tab:blue", "observer": "tab:green",
    "raw": "0.5", "notch": "tab:purple",
}  # fmt: skip


def _move_window(frame: pd.DataFrame, move_s: float) -> pd.DataFrame:
    return frame[frame["t"] <= move_s + 0.05]


def _shift_label(label: str, shift_ms: float | None) -> str:
    if shift_ms is None:
        return label
    return f"{label}: shift {shift_ms:+.1f} ms" if abs(shift_ms) >= 0.05 else f"{label}: shift 0.0 ms"


def velocity_figure(
    frame: pd.DataFrame,
    motor: int,
    move_s: float,
    path: Path,
    delays: dict[str, list[float | None]] | None = None,
) -> None:
    """Figs. 4-5: true, raw, filtered, observed and synthetic velocity of one motor (the paper's
    panel), a zoom beside it where the estimators differ most, and each estimate minus the true
    velocity below. ``delays``: the run's ``velocity_delay_ms`` (estimate(t) ≈ true(t + shift);
    negative = lag), shown in the legend."""
    f = _move_window(frame, move_s)
    t = f["t"].to_numpy()
    true = f[f"dtheta_rotor.m{motor}"].to_numpy()
    fig = plt.figure(figsize=(10, 7.2))
    grid = fig.add_gridspec(2, 3, height_ratios=[1.25, 1.0])
    ax = fig.add_subplot(grid[0, :2])
    zoom = fig.add_subplot(grid[0, 2])
    err_ax = fig.add_subplot(grid[1, :], sharex=ax)
    delays = delays or {}
    for col, style in VELOCITY_STYLES.items():
        name = col.removeprefix("velocity_")
        shift = delays.get(name, [None, None])[motor - 1] if col != "dtheta_rotor" else None
        ax.plot(t, f[f"{col}.m{motor}"], **{**style, "label": _shift_label(style["label"], shift)})
    ax.set(
        ylabel=f"motor {motor} velocity [rad/s]", title=f"Velocity of motor {motor} (model-correction run)"
    )
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=7.5, title="shift: estimate(t) ≈ true(t + shift)", title_fontsize=7)
    # zoom where the estimators differ most: around the largest filtered-velocity lag
    lag = np.abs(f[f"velocity_filtered.m{motor}"].to_numpy() - true)
    tc = float(t[int(np.argmax(lag))])
    window = (t > tc - 0.03) & (t < tc + 0.03)
    for col, style in VELOCITY_STYLES.items():
        zoom.plot(t[window], f[f"{col}.m{motor}"].to_numpy()[window],
                  **{k: v for k, v in style.items() if k != "label"})  # fmt: skip
    shown = np.concatenate(
        [f[f"{c}.m{motor}"].to_numpy()[window] for c in VELOCITY_STYLES if c != "velocity_raw"]
    )
    span = max(float(shown.max() - shown.min()), 1e-3)
    low, high = float(shown.min()) - 0.15 * span, float(shown.max()) + 0.15 * span
    zoom.set_ylim(low, high)
    raw_zoom = f[f"velocity_raw.m{motor}"].to_numpy()[window]
    clipped = " (raw clipped)" if raw_zoom.min() < low or raw_zoom.max() > high else ""
    zoom.set_title(f"zoom: {1e3 * (tc - 0.03):.0f}–{1e3 * (tc + 0.03):.0f} ms{clipped}", fontsize=8)
    zoom.tick_params(labelsize=7)
    zoom.grid(alpha=0.3)
    ax.axvspan(tc - 0.03, tc + 0.03, color="0.85", zorder=0)
    # each estimate minus the true velocity
    others = []
    for col, style in VELOCITY_STYLES.items():
        if col == "dtheta_rotor":
            continue
        e = f[f"{col}.m{motor}"].to_numpy() - true
        thin = {k: v for k, v in style.items() if k != "label"} | {
            "lw": 0.5 if col == "velocity_raw" else 0.9
        }
        err_ax.plot(t, e, **thin)
        if col != "velocity_raw":
            others.append(e)
    limit = 1.15 * max(float(np.max(np.abs(np.concatenate(others)))), 1e-6)
    raw_err = f[f"velocity_raw.m{motor}"].to_numpy() - true
    raw_rms = float(np.sqrt(np.mean(raw_err**2)))
    clipped = ", clipped to the axis" if np.max(np.abs(raw_err)) > limit else ""
    err_ax.set_ylim(-limit, limit)
    err_ax.axhline(0.0, color="k", lw=0.6)
    err_ax.set(xlabel="time [s]", ylabel="estimate − true [rad/s]")
    err_ax.set_title(f"Velocity error of each estimate (raw: RMS {raw_rms:.3g} rad/s{clipped})",
                     fontsize=9)  # fmt: skip
    err_ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


ANGLE_ERRORS = {
    "rotor": ("theta_rotor", "at the rotor: θref − θrotor (the encoder's angle)"),
    "link": ("theta_link", "at the link side: θref − θlink (after the flexible drive)"),
}


def tracking_figure(conventional: pd.DataFrame, correction: pd.DataFrame, motor: int, path: Path) -> None:
    """Figs. 6-7: tracking error of one motor, conventional (hairline) vs model correction (bold),
    at the rotor (the paper's motor tracking error) and at the link side."""
    fig, axes = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    for ax, (_, (angle, label)) in zip(axes, ANGLE_ERRORS.items(), strict=True):
        for frame, style in (
            (conventional, dict(color="tab:blue", lw=0.8, label="conventional")),
            (correction, dict(color="tab:red", lw=2.0, label="model correction")),
        ):
            err = 1e3 * (frame[f"theta_ref.m{motor}"] - frame[f"{angle}.m{motor}"])
            rms = float(np.sqrt(np.mean(err**2)))
            ax.plot(frame["t"], err, **{**style, "label": f"{style['label']} (RMS {rms:.3g} mrad)"})
        ax.set(ylabel="tracking error [mrad]", title=f"Motor {motor} tracking error {label}")
        ax.title.set_fontsize(10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def wafer_tracking_figure(conventional: pd.DataFrame, correction: pd.DataFrame, path: Path) -> None:
    """Companion of Figs. 6-7: the wafer's distance to its reference, conventional vs model correction."""
    fig, ax = plt.subplots(figsize=(8, 3.8))
    for frame, style in (
        (conventional, dict(color="tab:blue", lw=0.8, label="conventional")),
        (correction, dict(color="tab:red", lw=2.0, label="model correction")),
    ):
        err = 1e3 * frame["wafer_error"].to_numpy()
        rms = float(np.sqrt(np.mean(err**2)))
        ax.plot(frame["t"], err, **{**style, "label": f"{style['label']} (RMS {rms:.3g} mm)"})
    ax.set(xlabel="time [s]", ylabel="wafer error [mm]",
           title="Tracking error at the wafer: distance to its reference")  # fmt: skip
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def load_figure(folder: Path, experiments: list[str], variants: tuple[str, ...], path: Path) -> None:
    """Wafer deviation (mm, log) caused by each load experiment, every variant: the distance to the
    same variant's undisturbed run (the reproduce job's ``load/<experiment>/<variant>`` folders)."""
    fig, axes = plt.subplots(
        len(experiments), 1, figsize=(8, 2.6 * len(experiments)), sharex=True, squeeze=False
    )
    base = {v: read_timeseries(folder / v) for v in variants}
    for ax, name in zip(axes[:, 0], experiments, strict=True):
        for v in variants:
            frame = read_timeseries(folder / "load" / name / v)
            n = min(len(frame), len(base[v]))
            dev = np.hypot(
                frame["wafer_x"].to_numpy()[:n] - base[v]["wafer_x"].to_numpy()[:n],
                frame["wafer_y"].to_numpy()[:n] - base[v]["wafer_y"].to_numpy()[:n],
            )
            lw = 2.0 if v == "model-correction" else 1.0
            ax.semilogy(frame["t"].to_numpy()[:n], 1e3 * np.maximum(dev, 1e-9), color=VARIANT_COLOURS.get(v),
                        lw=lw, label=v)  # fmt: skip
        ax.axhline(1e3 * SETTLE_BAND_M, color="k", ls="--", lw=0.8, label=f"{1e3 * SETTLE_BAND_M:g} mm")
        ax.set_ylim(1e-4, None)
        ax.set(
            ylabel="deviation [mm]", title=f"Load experiment {name}: wafer deviation from the undisturbed run"
        )
        ax.title.set_fontsize(9)
        ax.grid(alpha=0.3, which="both")
    axes[0, 0].legend(fontsize=7, ncol=3)
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def wafer_error_figure(frames: dict[str, pd.DataFrame], path: Path) -> None:
    """Wafer position error (mm, log scale) of every variant."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, frame in frames.items():
        ax.semilogy(
            frame["t"],
            1e3 * np.maximum(frame["wafer_error"], 1e-9),
            color=VARIANT_COLOURS.get(name),
            lw=1.2,
            label=name,
        )
    band = 1e3 * MOVE_AND_SETTLE_BAND_M
    ax.axhline(band, color="k", ls="--", lw=0.8, label=f"±{1e3 * band:g} µm")
    ax.set(xlabel="time [s]", ylabel="wafer position error [mm]", title="Wafer error, all variants")
    ax.set_ylim(1e-4, None)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_figures(folder: Path, variants: tuple[str, ...], load: list[str] | None = None) -> dict[str, str]:
    """Write the paper's figures from the variant result folders under ``folder``; names by role.

    ``load``: the load experiments run under ``folder/load`` (one more figure).
    """
    frames = {v: read_timeseries(folder / v) for v in variants}
    mc = read_metrics(folder / "model-correction")
    move_s = mc["move_time_s"]
    out = {}
    for motor, (fv, ft) in enumerate(
        (
            ("fig4_velocity_motor1.png", "fig6_tracking_motor1.png"),
            ("fig5_velocity_motor2.png", "fig7_tracking_motor2.png"),
        ),
        1,
    ):
        velocity_figure(frames["model-correction"], motor, move_s, folder / fv, mc.get("velocity_delay_ms"))
        tracking_figure(frames["conventional"], frames["model-correction"], motor, folder / ft)
        out[f"velocity_motor{motor}"], out[f"tracking_motor{motor}"] = fv, ft
    wafer_tracking_figure(
        frames["conventional"], frames["model-correction"], folder / "fig6_7_tracking_wafer.png"
    )
    out["tracking_wafer"] = "fig6_7_tracking_wafer.png"
    wafer_error_figure(frames, folder / "wafer_error.png")
    out["wafer_error"] = "wafer_error.png"
    if load:
        load_figure(folder, load, variants, folder / "load_disturbance.png")
        out["load_disturbance"] = "load_disturbance.png"
    return out
