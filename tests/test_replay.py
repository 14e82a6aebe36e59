"""``ddrobot replay``: the estimators on a logged encoder signal reproduce a run's logged estimates;
bad logs are one line and exit 2."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ddrobot.cli import main

SHORT = ["--set", "trajectory.duration_s=0.3", "--set", "trajectory.settle_s=0.1"]


@pytest.fixture(scope="module")
def result(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run") / "mc"
    assert main(["simulate", *SHORT, "--out", str(out), "--json"]) == 0
    return out


def test_replay_of_a_result_folder_reproduces_its_logged_estimates(result: Path, tmp_path: Path) -> None:
    """With the logged v the estimates are the logged ones bit for bit; with the motion controller
    (v computed again from the logged angles and references) to rounding, and so are the torques:
    in saturated ticks v = M⁻¹ (τ − h) there comes from Pinocchio and LAPACK, in the run from the
    compiled kernels."""
    logged = pd.read_parquet(result / "timeseries.parquet")
    for controller, tolerance in (([], 0.0), (["--controller"], 1e-9)):
        out = tmp_path / f"replay{len(controller)}"
        assert main(["replay", str(result), *controller, "--out", str(out)]) == 0
        replayed = pd.read_parquet(out / "replay.parquet")
        for name in ("raw", "filtered", "observed", "synthetic", "notch"):
            for m in ("m1", "m2"):
                column = f"velocity_{name}.{m}"
                np.testing.assert_allclose(replayed[column], logged[column], rtol=0, atol=tolerance,
                                           err_msg=column)
        assert (out / "replay.png").stat().st_size > 10_000
        summary = json.loads((out / "replay.json").read_text())
        assert summary["samples"] == len(logged) and summary["rate_hz"] == 2000.0
    for m in ("m1", "m2"):
        np.testing.assert_allclose(replayed[f"tau.{m}"], logged[f"tau.{m}"], rtol=0, atol=1e-9)


def test_a_csv_log_of_a_real_drive(result: Path, tmp_path: Path) -> None:
    """A CSV with t and angles only: the observer runs with zero model input, the raw derivative
    is the backward difference."""
    logged = pd.read_parquet(result / "timeseries.parquet")
    csv = tmp_path / "drive.csv"
    logged[["t", "theta_encoder.m1", "theta_encoder.m2"]].to_csv(csv, index=False)
    out = tmp_path / "replay"
    assert main(["replay", str(csv), "--out", str(out)]) == 0
    replayed = pd.read_parquet(out / "replay.parquet")
    theta = logged["theta_encoder.m1"].to_numpy()
    np.testing.assert_allclose(replayed["velocity_raw.m1"].to_numpy()[1:], np.diff(theta) / 5e-4, rtol=1e-9)
    assert json.loads((out / "replay.json").read_text())["model_input"].startswith("zero")


def _bad(tmp_path: Path, name: str, frame: pd.DataFrame) -> Path:
    path = tmp_path / name
    frame.to_csv(path, index=False)
    return path


@pytest.mark.parametrize(
    "case,match",
    [
        ("unsorted", "increase strictly"),
        ("irregular", "irregular"),
        ("no_time", "no time column"),
        ("no_angles", "no angle columns"),
        ("nan", "not a finite number"),
        ("text", "must be numbers"),
    ],
)
def test_bad_logs_are_one_line_and_exit_2(case: str, match: str, tmp_path: Path, capsys) -> None:  # noqa: ANN001
    t = np.arange(50) * 5e-4
    frame = pd.DataFrame({"t": t, "theta_encoder.m1": np.sin(t), "theta_encoder.m2": np.cos(t)})
    if case == "unsorted":
        frame.loc[10, "t"] = frame.loc[5, "t"]
    elif case == "irregular":
        frame.loc[20:, "t"] += 2e-4
    elif case == "no_time":
        frame = frame.drop(columns="t")
    elif case == "no_angles":
        frame = frame.rename(columns={"theta_encoder.m1": "a", "theta_encoder.m2": "b"})
    elif case == "nan":
        frame.loc[7, "theta_encoder.m2"] = np.nan
    elif case == "text":
        frame["theta_encoder.m1"] = "x"
    log = _bad(tmp_path, f"{case}.csv", frame)
    out = tmp_path / "out"
    assert main(["replay", str(log), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0] and "LOG" in err[0], err
    assert not out.exists()
