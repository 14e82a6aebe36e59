"""``ddrobot simulate`` as a user runs it (docs/results.md, README.md): result folders, reruns, bad input."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from ddrobot.scenario import FEEDBACK_VARIANTS

SHORT = ["--set", "trajectory.duration_s=0.6", "--set", "trajectory.settle_s=0.2"]
# raw feedback sits in a saturated limit cycle (the 330 Hz resonance, docs/plant.md): slow to integrate
RAW_SHORT = ["--set", "trajectory.duration_s=0.3", "--set", "trajectory.settle_s=0.1"]
PER_MOTOR = (
    "tracking_error_rms",
    "tracking_error_peak",
    "peak_twist_rad",
    "peak_torque",
    "rms_torque",
)
ISSUE_KEYS = {
    "feedback",
    "tracking_error_rms",
    "tracking_error_peak",
    "wafer_error_peak_m",
    "settling_time_s",
    "residual_vibration_m",
    "move_and_settle_time_s",
    "peak_twist_rad",
    "velocity_error_rms",
    "peak_torque",
    "rms_torque",
    "peak_wafer_acceleration",
    "wafer_slip",
    "saturated",
    "diverged",
    "diverged_at_s",
    "sim_time_s",
    "wall_time_s",
}
TIMING = {"wall_time_s", "loop_wall_time_s", "real_time_factor"}


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    """``ddrobot ARGS`` in a subprocess (as the ``cli`` fixture does; module fixtures cannot use it)."""
    return subprocess.run(
        [sys.executable, "-m", "ddrobot.cli", *args], capture_output=True, text=True, timeout=600
    )


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """One CLI run per feedback variant on the (shortened) paper scenario, with --json."""
    out = {}
    for fb in FEEDBACK_VARIANTS:
        folder = tmp_path_factory.mktemp(f"sim_{fb}")
        proc = run_cli(
            "simulate",
            "--feedback",
            fb,
            *(RAW_SHORT if fb == "raw" else SHORT),
            "--out",
            str(folder),
            "--json",
        )
        out[fb] = (proc, folder)
    return out


@pytest.mark.parametrize("fb", FEEDBACK_VARIANTS)
def test_each_variant_writes_a_result(runs, fb):
    proc, folder = runs[fb]
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    for name in ("metrics.json", "timeseries.parquet", "scenario.toml"):
        assert (folder / name).is_file(), name
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["schema"] == "ddrobot.result/1"
    assert ISSUE_KEYS <= set(metrics), ISSUE_KEYS - set(metrics)
    assert metrics["feedback"] == fb
    assert {"raw", "filtered", "observed", "synthetic"} <= set(metrics["velocity_error_rms"])
    for key in PER_MOTOR:
        assert len(metrics[key]) == 2 and all(math.isfinite(v) for v in metrics[key]), key
    for v in metrics["velocity_error_rms"].values():
        assert len(v) == 2 and all(math.isfinite(x) and x >= 0 for x in v)
    for key in ("wafer_slip", "saturated", "diverged"):
        assert isinstance(metrics[key], bool), key
    # --json prints the same metrics
    assert json.loads(proc.stdout) == metrics
    frame = pd.read_parquet(folder / "timeseries.parquet")
    assert {"t", "wafer_x", "wafer_y", "theta_rotor.m1", "theta_rotor.m2"} <= set(frame.columns)
    assert frame["t"].iloc[-1] == pytest.approx(metrics["sim_time_s"])
    assert (folder / "scenario.toml").read_text().count(f'feedback = "{fb}"') == 1


@pytest.mark.parametrize("fb", ["conventional", "model-correction"])
def test_paper_loops_do_not_diverge(runs, fb):
    metrics = json.loads((runs[fb][1] / "metrics.json").read_text())
    assert metrics["diverged"] is False and metrics["diverged_at_s"] is None
    assert metrics["sim_time_s"] == pytest.approx(0.8)
    assert metrics["settling_time_s"] is not None and metrics["settling_time_s"] >= 0


def test_model_correction_beats_conventional_on_the_short_move(runs):
    """A sanity check of the claim on the 0.6 s move (measured 18x and 11x; the strict ≥ 10 check of
    the paper protocol is in test_closed_loop.py)."""
    conv = json.loads((runs["conventional"][1] / "metrics.json").read_text())["tracking_error_rms"]
    mc = json.loads((runs["model-correction"][1] / "metrics.json").read_text())["tracking_error_rms"]
    assert all(c > 5 * m for c, m in zip(conv, mc, strict=True)), (conv, mc)


def test_raw_feedback_is_reported_not_crashed(runs):
    proc, folder = runs["raw"]
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((folder / "metrics.json").read_text())
    # unstable small-signal loop held in a limit cycle by the torque limit
    assert metrics["saturated"] is True
    assert metrics["settling_time_s"] is None
    if metrics["diverged"]:
        assert metrics["diverged_at_s"] is not None


def test_rerun_from_saved_scenario_reproduces_metrics(runs, tmp_path):
    proc, folder = runs["model-correction"]
    again = tmp_path / "again"
    rerun = run_cli("simulate", str(folder / "scenario.toml"), "--out", str(again), "--json")
    assert rerun.returncode == 0, rerun.stderr
    first = json.loads((folder / "metrics.json").read_text())
    second = json.loads((again / "metrics.json").read_text())
    assert set(first) == set(second)
    for key in set(first) - TIMING:
        assert first[key] == second[key], key
    pd.testing.assert_frame_equal(
        pd.read_parquet(folder / "timeseries.parquet"), pd.read_parquet(again / "timeseries.parquet")
    )
    assert (again / "scenario.toml").read_text() == (folder / "scenario.toml").read_text()


def test_unsettled_wafer_has_null_settling_time(tmp_path, cli):
    """No settling time after the move and a conventional loop mm off its target: never settled."""
    out = tmp_path / "unsettled"
    proc = cli(
        "simulate",
        "--feedback",
        "conventional",
        "--set",
        "trajectory.duration_s=0.6",
        "--set",
        "trajectory.settle_s=0",
        "--out",
        str(out),
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    text = (out / "metrics.json").read_text()
    metrics = json.loads(text)
    assert metrics["settling_time_s"] is None
    assert metrics["residual_vibration_m"] is None
    assert '"settling_time_s": null' in text
    assert metrics["diverged"] is False


BAD_INPUT = {
    "unknown-key": ["--set", "plant.nonsense=1"],
    "wrong-type": ["--set", "plant.payload.mass=heavy"],
    "not-whole": ["--set", "sensor.counts_per_rev=1.5"],
    "no-equals": ["--set", "trajectory.duration_s"],
    "unknown-feedback": ["--feedback", "bogus"],
    "missing-file": ["{tmp}/does_not_exist.toml"],
    "malformed-toml": ["{tmp}/bad.toml"],
}


@pytest.mark.parametrize("case", BAD_INPUT)
def test_bad_input_exits_2_with_one_line(case, tmp_path, cli):
    (tmp_path / "bad.toml").write_text("[plant\nmass = \n")
    out = tmp_path / "out"
    args = [a.format(tmp=tmp_path) for a in BAD_INPUT[case]]
    proc = cli("simulate", *args, "--out", str(out))
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("ddrobot: error:")
    assert "Traceback" not in proc.stderr
    assert not (out / "metrics.json").exists()


def test_bench_reports_the_performance_figures(cli) -> None:
    out = cli("bench", "--quick", "--json")
    assert out.returncode == 0, out.stderr
    figures = json.loads(out.stdout)
    for key, unit in (("pinocchio_dynamics", "us"), ("python_plant_rhs", "us"), ("python_servo_tick", "us")):
        assert figures["components"][key]["value"] > 0 and figures["components"][key]["unit"] == unit
    run = figures["single_run"]
    assert run["engine"] == "c" and run["integrator"] == "rk4 x3 (auto)"
    assert run["rhs_per_tick"]["value"] == 12 and run["real_time_factor"]["value"] > 0
    env = figures["environment"]
    assert env["cores"] >= 1 and {"python", "numpy", "scipy", "numba", "pinocchio"} <= set(env["versions"])


def test_payload_from_the_urdf_or_from_the_scenario(cli, tmp_path) -> None:
    """A payload URDF carries its payload into the plant when plant.payload.use_urdf is set, the
    scenario's payload replaces it otherwise: each plant's mass matrix against the closed form of
    tests/test_model_reference.py (Table I by hand, payload of the given mass and inertia)."""
    from test_model_reference import WAFER, ref_mass_matrix

    from ddrobot import scenario as sc
    from ddrobot.simulation import build_plant

    heavy = (0.5, 2.5e-3, 0.0)  # kg, kg m², offset m
    urdf = tmp_path / "heavy.urdf"
    made = cli("info", "--payload-mass", "0.5", "--payload-inertia", "2.5e-3", "--write-urdf", str(urdf))
    assert made.returncode == 0, made.stderr

    def plant(**overrides):
        return build_plant(sc.resolve({}, overrides))

    plants = {  # name: (plant, the payload it must carry)
        "from the URDF": (plant(**{"robot.urdf": str(urdf), "plant.payload.use_urdf": True}), heavy),
        "from the scenario": (plant(**{"plant.payload.mass": 0.5, "plant.payload.inertia": 2.5e-3}), heavy),
        "the scenario's over the URDF's": (plant(**{"robot.urdf": str(urdf)}), WAFER),
        "default": (plant(), WAFER),
    }
    for theta in (np.array([1.2, -1.0]), np.array([0.3, -2.9]), np.array([-0.7, -3.6])):
        for name, (built, payload) in plants.items():
            np.testing.assert_allclose(built.model.mass_matrix(theta), ref_mass_matrix(theta, payload),
                                       rtol=1e-12, atol=1e-14, err_msg=name)  # fmt: skip
        # the payload acts: 0.44 kg more at the wafer adds about 0.06 kg m² to each diagonal term
        with_urdf, default = (plants[k][0].model.mass_matrix(theta) for k in ("from the URDF", "default"))
        added = with_urdf - default
        assert np.all(np.diag(added) > 0.03), added
