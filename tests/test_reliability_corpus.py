"""Bad input through the CLI: every case exits 2 with one line on stderr naming what is wrong, no
traceback, and leaves no result folder (or file) behind.

The cases are URDFs, scenario files, ``--set`` values, sweep specs, result folders for ``play`` and
output paths. Most run in this process through ``ddrobot.cli.main`` (what the ``ddrobot`` script
calls; file-descriptor capture, so a C library's stderr counts too); a sample runs as real
subprocesses to show the exit code and the absence of a traceback end to end. None simulates: every
one is refused before a run starts.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ddrobot import cli
from ddrobot import scenario as sc
from ddrobot.results import SCHEMA
from ddrobot.urdf_io import BUNDLED_URDF

ELBOW = '<origin xyz="0.25 0 0.03" rpy="0 0 0"/>'  # elbow and wrist joints: L1 = L2 = 0.25 m
SHORT = ["--set", "trajectory.duration_s=0.05", "--set", "trajectory.settle_s=0.0"]
Z_LIFT_URDF = BUNDLED_URDF.parent / "ddr_vacuum_robot_z.urdf"  # a robot of three motors


def _write(folder: Path, name: str, text: str) -> None:
    (folder / name).write_text(text)


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Bad URDFs, scenarios, sweep specs and result folders, made once for the module."""
    d = tmp_path_factory.mktemp("corpus")
    urdf = BUNDLED_URDF.read_text()
    assert urdf.count(ELBOW) == 2 and '<mass value="2.32"/>' in urdf
    _write(d, "malformed.urdf", "<robot name='x'><link name='a'>")
    _write(d, "not_robot.urdf", "<?xml version='1.0'?><model name='x'/>")
    _write(d, "negative_mass.urdf", urdf.replace('<mass value="2.32"/>', '<mass value="-1"/>', 1))
    _write(d, "prismatic.urdf", urdf.replace('type="revolute"', 'type="prismatic"', 1))
    _write(d, "floating.urdf", urdf.replace('type="revolute"', 'type="floating"', 1))
    _write(d, "unequal.urdf", urdf.replace(ELBOW, '<origin xyz="0.30 0 0.03" rpy="0 0 0"/>', 1))
    _write(d, "short.urdf", urdf.replace(ELBOW, '<origin xyz="0.02 0 0.03" rpy="0 0 0"/>'))
    # not a tree: Pinocchio (urdfdom) crashed the process on a loop, printed lines on the others
    closure = '<joint name="closure" type="fixed"><parent link="wafer"/><child link="{}"/></joint></robot>'
    assert urdf.count("</robot>") == 1 and urdf.count('<parent link="forearm"/>') == 1
    _write(d, "loop.urdf", urdf.replace("</robot>", closure.format("upper_arm")))
    _write(d, "loop_root.urdf", urdf.replace("</robot>", closure.format("base_link")))
    _write(d, "missing_parent.urdf", urdf.replace('<parent link="forearm"/>', '<parent link="foreamr"/>'))
    _write(d, "duplicate_link.urdf", urdf.replace("</robot>", '<link name="forearm"/></robot>'))
    _write(d, "duplicate_joint.urdf", urdf.replace('<joint name="wrist"', '<joint name="elbow"'))
    # logs for identify (the paper's scenario: two motors), each with one fault
    t = np.arange(4000) / 2000.0  # s, 2 kHz
    log = pd.DataFrame({"t": t, "theta_encoder.m1": 0.5 * np.sin(2 * np.pi * t), "theta_encoder.m2":
                        0.4 * np.cos(2 * np.pi * t), "tau_applied.m1": np.sin(3 * t) + 0.1,
                        "tau_applied.m2": np.cos(2 * t)})  # fmt: skip
    bad_logs = {
        "log_no_tau2": log.drop(columns="tau_applied.m2"),
        "log_nan": log.assign(**{"tau_applied.m1": log["tau_applied.m1"].where(t != t[10], np.nan)}),
        "log_inf": log.assign(**{"theta_encoder.m2": log["theta_encoder.m2"].where(t != t[7], np.inf)}),
        "log_text": log.assign(**{"tau_applied.m2": "high"}),
        "log_t_repeats": log.assign(t=np.where(np.arange(len(t)) == 10, t[9], t)),
        "log_t_gap": log.assign(t=t + np.where(np.arange(len(t)) >= 2000, 0.01, 0.0)),
        "log_short": log.iloc[:20],
        "log_three_encoders": log.assign(**{"theta_encoder.m3": 0.0}),
        "log_still": log.assign(**{"theta_encoder.m2": 0.3}),
        "log_zero_torque": log.assign(**{"tau_applied.m1": 0.0}),
        # both motors turn together: the elbow q2 = θ2 − θ1 never moves, the forearm's terms unseen
        "log_together": log.assign(**{"theta_encoder.m2": log["theta_encoder.m1"]}),
    }
    for name, frame in bad_logs.items():
        frame.to_csv(d / f"{name}.csv", index=False)
    log.to_csv(d / "log_ok.csv", index=False)
    # scenarios
    _write(d, "malformed.toml", "[plant\nmass = \n")
    _write(d, "unknown_key.toml", "[plant]\nnonsense = 1\n")
    _write(d, "wrong_type.toml", '[controller]\nrate_hz = "fast"\n')
    _write(d, "nyquist.toml", "[controller.observer]\nbandwidth_hz = 1500.0\n")
    _write(d, "missing_urdf.toml", '[robot]\nurdf = "no_such_robot.urdf"\n')
    steps = '[{kind = "radial", r_end = 0.95}]'
    _write(d, "sequence.toml", f'[trajectory]\nkind = "sequence"\nsequence = {steps}\n')
    # sweep specs
    paper = str(sc.PAPER_SCENARIO)
    _write(d, "sweep_unknown.toml", f'base = "{paper}"\ngird = {{}}\n')
    _write(d, "sweep_nyquist.toml", '[grid]\n"controller.filter.cutoff_hz" = [20.0, 1000.0]\n')
    _write(d, "sweep_negative.toml", '[grid]\n"controller.dob.bandwidth_hz" = [-1.0, 5.0]\n')
    _write(d, "sweep_key.toml", '[grid]\n"plant.payload.mas" = [0.0, 1.0]\n')
    _write(d, "sweep_zip.toml", '[zip]\n"plant.payload.mass" = [0.0, 1.0]\n"plant.payload.inertia" = [0.0]\n')
    _write(d, "sweep_repeats.toml", "repeats = 0\n")
    _write(d, "sweep_base.toml", 'base = "no_such_base.toml"\n')
    _write(d, "sweep_scalar.toml", '[grid]\n"plant.payload.mass" = 0.5\n')
    _write(d, "sweep_malformed.toml", "[grid\n")
    _write(d, "sweep_ok.toml", '[set]\n"trajectory.duration_s" = 0.05\n[grid]\n"sensor.seed" = [1, 2]\n')
    # result folders for play
    (d / "empty_result").mkdir()
    good_metrics = json.dumps({"schema": SCHEMA, "feedback": "conventional"})
    scenario_toml = sc.to_toml(sc.resolve({}))
    columns = ["t", "theta_rotor.m1", "theta_rotor.m2", "theta_link.m1", "theta_link.m2",
               "wafer_x", "wafer_y", "wafer_ref_x", "wafer_ref_y"]  # fmt: skip
    for name, metrics, frame, scen in (
        ("no_timeseries", good_metrics, None, scenario_toml),
        ("corrupt_parquet", good_metrics, b"PAR1 this is not parquet", scenario_toml),
        ("bad_json", "{schema: nope", pd.DataFrame({"t": [0.0, 1.0]}), scenario_toml),
        ("bad_scenario", good_metrics, pd.DataFrame({"t": [0.0, 1.0]}), "[robot\n"),
        ("missing_columns", good_metrics, pd.DataFrame({"t": [0.0, 1.0]}), scenario_toml),
        ("strings", good_metrics, pd.DataFrame({c: ["a", "b"] for c in columns}), scenario_toml),
        ("backwards", good_metrics, pd.DataFrame({c: [1.0, 0.0] for c in columns}), scenario_toml),
        ("gone_urdf", good_metrics, pd.DataFrame({c: [0.0, 1.0] for c in columns}),
         scenario_toml.replace(str(BUNDLED_URDF), str(d / "gone.urdf"))),
    ):  # fmt: skip
        folder = d / name
        folder.mkdir()
        (folder / "metrics.json").write_text(metrics)
        if isinstance(frame, bytes):
            (folder / "timeseries.parquet").write_bytes(frame)
        elif frame is not None:
            frame.to_parquet(folder / "timeseries.parquet")
        (folder / "scenario.toml").write_text(scen)
    _write(d, "a_file", "not a folder\n")
    return d


def _sim(*sets: str) -> list[str]:
    """``simulate`` of a short move with ``--set`` overrides."""
    return ["simulate", *SHORT, *(a for s in sets for a in ("--set", s)), "--out", "{out}"]


def _file(command: str, name: str, *extra: str) -> list[str]:
    """``COMMAND {d}/NAME ... --out {out}`` (a scenario or a sweep spec from the fixture)."""
    return [command, f"{{d}}/{name}", *extra, "--out", "{out}"]


def _excite(*extra: str) -> list[str]:
    """``excite ... --out {out}`` on the paper's scenario."""
    return ["excite", *extra, "--out", "{out}"]


def _identify(log: str, *extra: str) -> list[str]:
    """``identify {d}/LOG.csv ... --out {out}`` (a log from the fixture, the paper's scenario)."""
    return ["identify", f"{{d}}/{log}.csv", *extra, "--out", "{out}"]


def _play(name: str, *extra: str) -> list[str]:
    """``play {d}/NAME ... --html {out}`` (a result folder from the fixture)."""
    return ["play", f"{{d}}/{name}", *extra, "--html", "{out}"]


# id: (argv, words the one line must contain). {d}: the files fixture, {out}: a path that must
# not exist afterwards.
CASES: dict[str, tuple[list[str], tuple[str, ...]]] = {
    # --set values outside their ranges (the issue's known gaps first)
    "observer-above-nyquist-1MHz": (
        _sim("controller.observer.bandwidth_hz=1000000"),
        ("controller.observer.bandwidth_hz", "1000000", "Nyquist"),
    ),
    "observer-above-nyquist": (_sim("controller.observer.bandwidth_hz=1500"), ("observer", "< 1000")),
    "filter-at-nyquist": (_sim("controller.filter.cutoff_hz=1000"), ("filter.cutoff_hz", "Nyquist")),
    "dob-negative": (_sim("controller.dob.bandwidth_hz=-1"), ("dob.bandwidth_hz", "-1", "0 = off")),
    "sine-frequency-negative": (_sim("plant.disturbance.sine_frequency_hz=-1"), ("sine_frequency_hz", "≥ 0")),
    "notch-at-nyquist": (_sim("controller.notch.center_hz=1000"), ("controller.notch.center_hz",)),
    "pd-above-nyquist": (_sim("controller.pd.bandwidth_hz=2000"), ("controller.pd.bandwidth_hz",)),
    "pd-damping-zero": (_sim("controller.pd.damping=0"), ("controller.pd.damping", "> 0")),
    "observer-damping-negative": (_sim("controller.observer.damping=-0.7"), ("controller.observer.damping",)),
    "rate-zero": (_sim("controller.rate_hz=0"), ("controller.rate_hz", "> 0 Hz")),
    "rate-nan": (_sim("controller.rate_hz=nan"), ("controller.rate_hz", "finite")),
    "rate-run-too-long": (_sim("controller.rate_hz=1e9"), ("trajectory", "servo periods")),
    "duration-too-long": (_sim("trajectory.duration_s=1e9"), ("trajectory", "1,000,000 servo periods")),
    "duration-zero": (_sim("trajectory.duration_s=0"), ("trajectory.duration_s", "> 0")),
    "settle-negative": (_sim("trajectory.settle_s=-1"), ("trajectory.settle_s", "≥ 0 s")),
    "settle-string": (_sim("trajectory.settle_s=soon"), ("trajectory.settle_s", "'soon'")),
    "settle-list": (_sim("trajectory.settle_s=[]"), ("trajectory.settle_s", "[]")),
    "r-end-outside-workspace": (_sim("trajectory.r_end=0.9"), ("trajectory.r_end", "r = 0.9 m", "workspace")),
    "r-start-outside-workspace": (_sim("trajectory.r_start=-1"), ("trajectory.r_start", "workspace")),
    "kind-unknown": (
        _sim('trajectory.kind="spiral"'), ("trajectory.kind", "radial, rotational, step, sequence")
    ),
    "s-curve-without-limits": (_sim('trajectory.profile="s-curve"'), ("trajectory.v_max", "missing")),
    "trajectory-unknown-key": (_sim("trajectory.speed=1"), ("trajectory.speed", "unknown key")),
    "delay-too-long": (_sim("controller.delay_samples=101"), ("controller.delay_samples", "≤ 100")),
    "delay-not-whole": (_sim("controller.delay_samples=1.5"), ("controller.delay_samples", "whole number")),
    "counts-negative": (_sim("sensor.counts_per_rev=-1"), ("sensor.counts_per_rev", "≥ 0")),
    "noise-without-counts": (_sim("sensor.counts_per_rev=0"), ("sensor.noise_counts", "counts_per_rev = 0")),
    "seed-negative": (_sim("sensor.seed=-1"), ("sensor.seed", "whole number ≥ 0")),
    "seed-infinite": (_sim("sensor.seed=1e400"), ("sensor.seed", "inf", "whole number")),
    "torque-limit-zero": (_sim("plant.torque_limit=[30.0, 0.0]"), ("plant.torque_limit", "each > 0 N m")),
    "torque-limit-3-motors": (_sim("plant.torque_limit=[1.0, 2.0, 3.0]"), ("torque_limit", "one per motor")),
    "rotor-inertia-zero-flex": (_sim("robot.rotor_inertia=0"), ("robot.rotor_inertia", "plant.flex.enabled")),
    "flex-damping-one": (_sim("plant.flex.damping=1"), ("plant.flex.damping", "< 1")),
    "flex-stiffness-3-values": (_sim("plant.flex.stiffness=[1.0, 2.0, 3.0]"), ("stiffness", "one per motor")),
    "friction-smoothing-zero": (_sim("plant.friction.smoothing=0"), ("friction.smoothing", "> 0 rad/s")),
    "viscous-negative": (_sim("plant.friction.viscous=-0.05"), ("plant.friction.viscous", "each ≥ 0")),
    "payload-mass-negative": (_sim("plant.payload.mass=-1"), ("plant.payload.mass", "≥ 0 kg")),
    "payload-without-inertia": (_sim("plant.payload.inertia=0"), ("plant.payload.inertia", "> 0 kg m²")),
    "mass-scale-zero": (_sim("controller.model.mass_scale=0"), ("controller.model.mass_scale", "> 0")),
    "lag-negative": (_sim("plant.current_loop_lag_s=-1e-3"), ("plant.current_loop_lag_s", "0 = ideal")),
    "substeps-zero": (_sim("sim.substeps=0"), ("sim.substeps", "≥ 1 and ≤ 1000")),
    "substeps-huge": (_sim("sim.substeps=100000"), ("sim.substeps", "≤ 1000")),
    "rtol-too-small": (_sim("sim.rtol=1e-20"), ("sim.rtol", "≥ 1e-13")),
    "atol-one": (_sim("sim.atol=1"), ("sim.atol", "< 1")),
    "max-velocity-zero": (_sim("sim.max_velocity=0"), ("sim.max_velocity", "> 0 rad/s")),
    "integrator-unknown": (_sim('sim.integrator="euler"'), ("sim.integrator", "rk4")),
    "engine-compiled-with-scipy": (_sim('sim.engine="compiled"', 'sim.integrator="RK45"'), ("sim.engine",)),
    "unknown-key": (_sim("plant.nonsense=1"), ("plant.nonsense", "unknown key")),
    "wrong-type": (_sim("plant.payload.mass=heavy"), ("plant.payload.mass", "must be a number")),
    "table-replaced": (_sim("plant.payload=1"), ("plant.payload", "table")),
    "set-without-equals": (["simulate", "--set", "trajectory.duration_s", "--out", "{out}"], ("=value",)),
    "set-empty-key": (["simulate", "--set", "=1", "--out", "{out}"], ("--set", "no valid key")),
    "feedback-unknown": (["simulate", "--feedback", "bogus", "--out", "{out}"], ("controller.feedback",)),
    "no-out": (["simulate"], ("--out",)),
    # URDFs
    "urdf-missing": (_sim('robot.urdf="{d}/nope.urdf"'), ("robot.urdf", "does not exist")),
    "urdf-malformed": (_sim('robot.urdf="{d}/malformed.urdf"'), ("robot.urdf", "malformed XML")),
    "urdf-not-a-robot": (_sim('robot.urdf="{d}/not_robot.urdf"'), ("robot.urdf", "<robot>")),
    "urdf-negative-mass": (_sim('robot.urdf="{d}/negative_mass.urdf"'), ("robot.urdf", "mass -1.0 kg")),
    # a prismatic shoulder loads (any robot), but it is no radial arm for the paper's radial move
    "urdf-prismatic": (_sim('robot.urdf="{d}/prismatic.urdf"'), ("trajectory.kind", "radial arm")),
    "urdf-floating": (_sim('robot.urdf="{d}/floating.urdf"'), ("robot.urdf", "floating")),
    "urdf-unequal-links": (_sim('robot.urdf="{d}/unequal.urdf"'), ("robot.urdf", "equal link lengths")),
    "urdf-workspace-misses-mid-stroke": (_sim('robot.urdf="{d}/short.urdf"'), ("robot.urdf", "mid-stroke")),
    "urdf-a-folder": (_sim('robot.urdf="{d}"'), ("robot.urdf", "not a file")),
    "urdf-nul-byte": (_sim('robot.urdf="a\\u0000b"'), ("robot.urdf", "not a usable path")),
    "info-urdf-malformed": (["info", "--urdf", "{d}/malformed.urdf"], ("malformed XML",)),
    "info-theta": (["info", "--theta", "1,x"], ("--theta",)),
    # URDFs that are not a tree, checked before Pinocchio reads them (a loop crashed the process)
    "info-urdf-loop": (["info", "--urdf", "{d}/loop.urdf"], ("loop.urdf", "'upper_arm'", "kinematic loop")),
    "urdf-loop": (_sim('robot.urdf="{d}/loop.urdf"'), ("robot.urdf", "'closure'", "at most one joint")),
    "urdf-loop-through-the-root": (
        _sim('robot.urdf="{d}/loop_root.urdf"'), ("robot.urdf", "'closure'", "'base_link'", "kinematic loop")
    ),
    "info-urdf-loop-through-the-root": (["info", "--urdf", "{d}/loop_root.urdf"], ("kinematic loop",)),
    "urdf-missing-parent": (
        _sim('robot.urdf="{d}/missing_parent.urdf"'), ("robot.urdf", "'wrist'", "'foreamr'", "does not exist")
    ),
    "urdf-duplicate-link": (_sim('robot.urdf="{d}/duplicate_link.urdf"'), ("'forearm'", "appears twice")),
    "urdf-duplicate-joint": (_sim('robot.urdf="{d}/duplicate_joint.urdf"'), ("'elbow'", "appears twice")),
    "controller-urdf-loop": (
        _sim('controller.model.urdf="{d}/loop.urdf"'), ("controller.model.urdf", "kinematic loop")
    ),
    "controller-urdf-of-another-robot": (
        _sim(f'controller.model.urdf="{Z_LIFT_URDF}"'),
        ("controller.model.urdf", "3 motors", "robot.urdf's robot 2"),
    ),
    "analyze-urdf-loop": (
        ["analyze", "--set", 'robot.urdf="{d}/loop.urdf"', "--out", "{out}"], ("robot.urdf", "kinematic loop")
    ),
    # ddrobot excite: every option finite and in range, the output path, before the design
    "excite-frequency-zero": (_excite("--frequency-hz", "0"), ("--frequency-hz", "0.0", "> 0")),
    "excite-frequency-inf": (_excite("--frequency-hz", "inf"), ("--frequency-hz", "inf", "finite")),
    "excite-frequency-nan": (_excite("--frequency-hz", "nan"), ("--frequency-hz", "nan", "finite")),
    "excite-harmonics-zero": (_excite("--harmonics", "0"), ("--harmonics", "whole number ≥ 1")),
    "excite-top-harmonic": (_excite("--harmonics", "10", "--frequency-hz", "1"), ("--harmonics", "10 Hz")),
    "excite-periods-two": (_excite("--periods", "2"), ("--periods", "≥ 3", "held out")),
    "excite-too-long": (_excite("--frequency-hz", "1e-5"), ("--periods", "servo periods")),
    "excite-torque-fraction": (_excite("--torque-fraction", "1.5"), ("--torque-fraction", "1.5", "≤ 1")),
    "excite-torque-fraction-zero": (_excite("--torque-fraction", "0"), ("--torque-fraction", "> 0")),
    "excite-max-velocity": (_excite("--max-velocity", "-1"), ("--max-velocity", "-1.0", "> 0 rad/s")),
    "excite-max-excursion": (_excite("--max-excursion", "inf"), ("--max-excursion", "finite")),
    "excite-flex-negative": (_excite("--flex-acceleration", "-1"), ("--flex-acceleration", "≥ 0")),
    "excite-maxiter": (_excite("--maxiter", "-5"), ("--maxiter", "-5", "whole number ≥ 1")),
    "excite-bad-set": (_excite("--set", "controller.rate_hz=0"), ("controller.rate_hz", "> 0 Hz")),
    "excite-urdf-loop": (_excite("--set", 'robot.urdf="{d}/loop.urdf"'), ("robot.urdf", "kinematic loop")),
    "excite-out-is-a-file": (["excite", "--out", "{d}/a_file"], ("--out", "not a folder")),
    # ddrobot identify: its options, every log column, the output path
    "identify-cutoff-zero": (_identify("log_ok", "--cutoff-hz", "0"), ("--cutoff-hz", "0.0", "> 0 Hz")),
    "identify-cutoff-inf": (_identify("log_ok", "--cutoff-hz", "inf"), ("--cutoff-hz", "inf", "finite")),
    "identify-cutoff-above-nyquist": (_identify("log_ok", "--cutoff-hz", "1000"), ("--cutoff-hz", "0.45")),
    "identify-min-speed-negative": (_identify("log_ok", "--min-speed", "-1"), ("--min-speed", "≥ 0")),
    "identify-smoothing-negative": (
        _identify("log_ok", "--coulomb-smoothing", "-0.1"), ("--coulomb-smoothing", "-0.1", "≥ 0")
    ),
    "identify-log-missing": (_identify("nope"), ("LOG", "does not exist")),
    "identify-log-no-torque-of-motor-2": (_identify("log_no_tau2"), ("'tau_applied.m2'", "2 motors")),
    "identify-log-nan": (_identify("log_nan"), ("'tau_applied.m1'", "nan", "row 10", "finite")),
    "identify-log-inf": (_identify("log_inf"), ("'theta_encoder.m2'", "inf", "row 7")),
    "identify-log-text": (_identify("log_text"), ("'tau_applied.m2'", "'high'")),
    "identify-log-time-repeats": (_identify("log_t_repeats"), ("column 't'", "row 10", "increase")),
    "identify-log-time-gap": (_identify("log_t_gap"), ("column 't'", "row 2000", "evenly spaced")),
    "identify-log-short": (_identify("log_short"), ("20 rows", "at least 50")),
    "identify-log-three-encoders": (_identify("log_three_encoders"), ("3 encoder columns", "2 motors")),
    "identify-log-motor-still": (_identify("log_still"), ("'theta_encoder.m2'", "never moves")),
    "identify-log-zero-torque": (_identify("log_zero_torque"), ("'tau_applied.m1'", "0 throughout")),
    "identify-log-not-excited": (_identify("log_together"), ("too poor", "cannot see", "elbow")),
    "identify-out-is-a-file": (
        ["identify", "{d}/log_ok.csv", "--out", "{d}/a_file"], ("--out", "not a folder")
    ),
    # ddrobot export
    "export-precision": (["export", "--precision", "half", "--out", "{out}"], ("--precision", "'half'")),
    "export-bad-set": (["export", "--set", "controller.pd.damping=0", "--out", "{out}"], ("pd.damping",)),
    "export-urdf-loop": (
        ["export", "--set", 'robot.urdf="{d}/loop.urdf"', "--out", "{out}"], ("robot.urdf", "kinematic loop")
    ),
    "export-out-is-a-file": (["export", "--out", "{d}/a_file"], ("--out", "not a folder")),
    # scenario files
    "scenario-missing": (_file("simulate", "nope.toml"), ("scenario", "does not exist")),
    "scenario-malformed": (_file("simulate", "malformed.toml"), ("not valid TOML",)),
    "scenario-unknown-key": (_file("simulate", "unknown_key.toml"), ("plant.nonsense",)),
    "scenario-wrong-type": (_file("simulate", "wrong_type.toml"), ("controller.rate_hz", "'fast'")),
    "scenario-above-nyquist": (_file("simulate", "nyquist.toml"), ("observer.bandwidth_hz",)),
    "scenario-urdf-missing": (_file("simulate", "missing_urdf.toml"), ("robot.urdf", "no_such_robot.urdf")),
    "scenario-sequence-outside": (_file("simulate", "sequence.toml"), ("trajectory.sequence[0].r_end",)),
    "analyze-above-nyquist": (
        ["analyze", "--set", "controller.filter.cutoff_hz=5000", "--out", "{out}"], ("filter.cutoff_hz",)
    ),
    # output paths
    "out-is-a-file": (["simulate", *SHORT, "--out", "{d}/a_file"], ("--out", "not a folder")),
    "out-under-a-file": (["simulate", *SHORT, "--out", "{d}/a_file/run"], ("--out", "a_file exists and")),
    "out-under-proc": (["simulate", *SHORT, "--out", "/proc/ddrobot-test/run"], ("--out", "/proc/ddrobot")),
    "reproduce-out-is-a-file": (["reproduce", "--quick", "--out", "{d}/a_file"], ("--out", "not a folder")),
    "reproduce-workers-zero": (["reproduce", "--workers", "0", "--out", "{out}"], ("--workers", "from 1 to")),
    # sweep specs
    "sweep-missing": (_file("sweep", "nope.toml"), ("sweep spec", "does not exist")),
    "sweep-malformed": (_file("sweep", "sweep_malformed.toml"), ("not valid TOML",)),
    "sweep-unknown-key": (_file("sweep", "sweep_unknown.toml"), ("gird", "unknown key")),
    "sweep-at-nyquist": (_file("sweep", "sweep_nyquist.toml"), ("controller.filter.cutoff_hz",)),
    "sweep-negative": (_file("sweep", "sweep_negative.toml"), ("controller.dob.bandwidth_hz",)),
    "sweep-scenario-key": (_file("sweep", "sweep_key.toml"), ("plant.payload.mas", "unknown key")),
    "sweep-zip-lengths": (_file("sweep", "sweep_zip.toml"), ("zip", "equal lengths")),
    "sweep-repeats-zero": (_file("sweep", "sweep_repeats.toml"), ("repeats", "≥ 1")),
    "sweep-base-missing": (_file("sweep", "sweep_base.toml"), ("no_such_base.toml",)),
    "sweep-grid-not-a-list": (_file("sweep", "sweep_scalar.toml"), ("grid.plant.payload.mass",)),
    "sweep-out-is-a-file": (["sweep", "{d}/sweep_ok.toml", "--out", "{d}/a_file"], ("--out", "not a folder")),
    "sweep-workers-zero": (_file("sweep", "sweep_ok.toml", "--workers", "0"), ("--workers",)),
    # result folders for play
    "play-missing-folder": (_play("nope"), ("nope", "not a ddrobot result folder")),
    "play-empty-folder": (_play("empty_result"), ("empty_result", "no valid metrics.json")),
    "play-no-timeseries": (_play("no_timeseries"), ("no timeseries.parquet",)),
    "play-corrupt-parquet": (_play("corrupt_parquet"), ("not a readable Parquet file",)),
    "play-bad-metrics-json": (_play("bad_json"), ("bad_json", "not a ddrobot result")),
    "play-bad-scenario": (_play("bad_scenario"), ("scenario.toml", "not valid TOML")),
    "play-missing-columns": (_play("missing_columns"), ("no time series theta_rotor.m1",)),
    "play-strings": (_play("strings"), ("aren't numbers",)),
    "play-backwards": (_play("backwards"), ("increasing times",)),
    "play-urdf-gone": (_play("gone_urdf"), ("gone.urdf", "does not exist")),
    "play-html-is-a-folder": (["play", "{d}/backwards", "--html", "{d}"], ("--html", "is a folder")),
    "play-speed-zero": (_play("backwards", "--speed", "0"), ("--speed",)),
}
# Run again as real processes: one or more of every kind of input.
SUBPROCESS = (
    "observer-above-nyquist-1MHz", "urdf-malformed", "out-under-proc", "sweep-at-nyquist",
    "play-corrupt-parquet", "info-urdf-loop", "urdf-loop-through-the-root", "identify-log-nan",
)  # fmt: skip


def _argv(case: str, files: Path, out: Path) -> list[str]:
    return [a.replace("{d}", str(files)).replace("{out}", str(out)) for a in CASES[case][0]]


def _check_one_line(code: int, stderr: str, case: str, files: Path) -> str:
    assert code == 2, (case, code, stderr)
    assert "Traceback" not in stderr, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, (case, stderr)
    line = lines[0]
    assert line.startswith("ddrobot: error:"), line
    for word in CASES[case][1]:
        assert word.replace("{d}", str(files)) in line, (case, word, line)
    return line


def test_the_corpus_is_large() -> None:
    assert len(CASES) >= 40
    assert set(SUBPROCESS) <= set(CASES)


@pytest.mark.parametrize("case", CASES)
def test_bad_input_is_one_line_and_exit_2(
    case: str, files: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "result"
    t0 = time.perf_counter()
    code = cli.main(_argv(case, files, out))
    elapsed = time.perf_counter() - t0
    captured = capfd.readouterr()
    _check_one_line(code, captured.err, case, files)
    assert captured.out == ""
    assert not out.exists(), f"{case} left {out} behind"
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    assert elapsed < 20, f"{case}: refused after {elapsed:.1f} s"


def test_bad_input_as_real_processes(files: Path, tmp_path: Path) -> None:
    """The sample, each as ``python -m ddrobot.cli`` (two at a time: each pays the imports)."""
    procs: dict[str, tuple[subprocess.Popen[str], Path, float]] = {}
    pending = list(SUBPROCESS)
    results: dict[str, tuple[int, str, float]] = {}
    while pending or procs:
        while pending and len(procs) < 2:
            case = pending.pop(0)
            out = tmp_path / case
            cmd = [sys.executable, "-m", "ddrobot.cli", *_argv(case, files, out)]
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            procs[case] = (proc, out, time.perf_counter())
        case, (proc, out, t0) = next(iter(procs.items()))
        _, err = proc.communicate(timeout=120)
        results[case] = (proc.returncode, err, time.perf_counter() - t0)
        del procs[case]
        assert not out.exists(), f"{case} left {out} behind"
    for case, (code, err, _) in results.items():
        _check_one_line(code, err, case, files)
    assert max(t for *_, t in results.values()) < 60, results


def test_a_controller_model_of_another_robot_is_blamed_on_the_key_the_user_set(
    files: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """controller.model.urdf of the three-motor θ-R-Z handler on the two-motor arm: the line names
    controller.model.urdf, never robot.rotor_inertia (which the controller's rotors default to)."""
    argv = [a.replace("{out}", str(tmp_path / "r")) for a in CASES["controller-urdf-of-another-robot"][0]]
    assert cli.main(argv) == 2
    line = capfd.readouterr().err.strip()
    assert line.startswith("ddrobot: error: controller.model.urdf:") and "rotor_inertia" not in line, line


@pytest.mark.parametrize(
    ("argv", "work"),
    [
        (["excite", "--out", "{d}/a_file"], ("ddrobot.excite", "design_excitation")),
        (["identify", "{d}/log_ok.csv", "--out", "{d}/a_file"], ("ddrobot.identify", "identify")),
        (["identify", "{d}/log_ok.csv", "--out", "{d}/a_file"],
         ("ddrobot.identify", "read_identification_log")),  # fmt: skip
        (["export", "--out", "{d}/a_file"], ("ddrobot.simulation", "build_servo")),
        (["excite", "--frequency-hz", "inf", "--out", "{d}/r"], ("ddrobot.scenario", "load")),
        (["identify", "{d}/log_ok.csv", "--cutoff-hz", "-1", "--out", "{d}/r"], ("ddrobot.scenario", "load")),
    ],
)
def test_a_bad_out_or_option_is_refused_before_the_work(
    argv: list[str], work: tuple[str, str], files: Path, monkeypatch: pytest.MonkeyPatch,
    capfd: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    """An --out naming a file, or a bad option, is refused before the design, the log or the servo:
    the function that would do the work is replaced by one that fails the test."""
    import importlib

    def started(*args: object, **kwargs: object) -> None:
        raise AssertionError(f"{work[1]} ran before the refusal")

    monkeypatch.setattr(importlib.import_module(work[0]), work[1], started)
    assert cli.main([a.replace("{d}", str(files)) for a in argv]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ddrobot: error: --"), err
    assert not (files / "r").exists()
