"""The paper's figures from result folders (matplotlib, Agg backend, PNG)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from ddrobot.results import read_metrics, read_timeseries  # noqa: E402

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


def velocity_figure(frame: pd.DataFrame, motor: int, move_s: float, path: Path) -> None:
    """Figs. 4-5: true, raw, filtered, observed and synthetic velocity of one motor, with a zoom."""
    f = _move_window(frame, move_s)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for col, style in VELOCITY_STYLES.items():
        ax.plot(f["t"], f[f"{col}.m{motor}"], **style)
    ax.set(
        xlabel="time [s]",
        ylabel=f"motor {motor} velocity [rad/s]",
        title=f"Velocity of motor {motor} (model-correction run)",
    )
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    # zoom where the estimators differ most: around the largest filtered-velocity lag
    lag = np.abs(f[f"velocity_filtered.m{motor}"] - f[f"dtheta_rotor.m{motor}"]).to_numpy()
    tc = float(f["t"].to_numpy()[int(np.argmax(lag))])
    z = f[(f["t"] > tc - 0.03) & (f["t"] < tc + 0.03)]
    inset = ax.inset_axes([0.62, 0.55, 0.36, 0.4])
    for col, style in VELOCITY_STYLES.items():
        inset.plot(z["t"], z[f"{col}.m{motor}"], **{k: v for k, v in style.items() if k != "label"})
    true = z[f"dtheta_rotor.m{motor}"]
    span = max(float(true.max() - true.min()), 1e-3)
    inset.set_ylim(float(true.min()) - 0.6 * span, float(true.max()) + 0.6 * span)
    inset.set_title(f"zoom at t = {tc:.2f} s", fontsize=8)
    inset.tick_params(labelsize=7)
    ax.indicate_inset_zoom(inset, edgecolor="0.4")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def tracking_figure(conventional: pd.DataFrame, correction: pd.DataFrame, motor: int, path: Path) -> None:
    """Figs. 6-7: tracking error of one motor, conventional (hairline) vs model correction (bold)."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for frame, style in (
        (conventional, dict(color="tab:blue", lw=0.8, label="conventional")),
        (correction, dict(color="tab:red", lw=2.0, label="model correction")),
    ):
        err = 1e3 * (frame[f"theta_ref.m{motor}"] - frame[f"theta_rotor.m{motor}"])
        ax.plot(frame["t"], err, **style)
    ax.set(
        xlabel="time [s]",
        ylabel=f"motor {motor} tracking error [mrad]",
        title=f"Tracking error of motor {motor}",
    )
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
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
    ax.axhline(0.05, color="k", ls="--", lw=0.8, label="±50 µm")
    ax.set(xlabel="time [s]", ylabel="wafer position error [mm]", title="Wafer error, all variants")
    ax.set_ylim(1e-4, None)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_figures(folder: Path, variants: tuple[str, ...]) -> dict[str, str]:
    """Write the paper's figures from the variant result folders under ``folder``; names by role."""
    frames = {v: read_timeseries(folder / v) for v in variants}
    move_s = read_metrics(folder / "model-correction")["move_time_s"]
    out = {}
    for motor, (fv, ft) in enumerate(
        (
            ("fig4_velocity_motor1.png", "fig6_tracking_motor1.png"),
            ("fig5_velocity_motor2.png", "fig7_tracking_motor2.png"),
        ),
        1,
    ):
        velocity_figure(frames["model-correction"], motor, move_s, folder / fv)
        tracking_figure(frames["conventional"], frames["model-correction"], motor, folder / ft)
        out[f"velocity_motor{motor}"], out[f"tracking_motor{motor}"] = fv, ft
    wafer_error_figure(frames, folder / "wafer_error.png")
    out["wafer_error"] = "wafer_error.png"
    return out
