"""The generated engine (ddrobot/engine): its build cache under concurrent builds, the fallback
without a C compiler, the substeps it picks against the plant's eigenvalues from CasADi's own
Jacobian (an independent path: automatic differentiation, not the differences the choice uses),
refusals that name the mode or friction term, and the accuracy bound against scipy's DOP853 at
rtol 1e-10 on other robots (ideal encoders)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ci_tools import unavailable

from ddrobot import scenario as sc
from ddrobot.engine import substeps as rk4
from ddrobot.errors import InputError
from ddrobot.simulation import build_plant, simulate

ROOT = Path(__file__).resolve().parents[1]
UR5 = ROOT / "experiments" / "ur5_joint_move.toml"
Z_LIFT = ROOT / "experiments" / "z_lift_move.toml"
IDEAL = {"sensor.counts_per_rev": 0, "sensor.noise_counts": 0.0}
SHORT = {"trajectory.duration_s": 0.6, "trajectory.settle_s": 0.1}  # UR5's move within its speed limit
TIGHT = {"sim.integrator": "ode:dop853", "sim.rtol": 1e-10, "sim.atol": 1e-12}

_RUN = """
import json, sys
from ddrobot import scenario as sc
from ddrobot.simulation import simulate
out = []
for seed in (1, 2):
    m = simulate(sc.resolve(None, {"trajectory.duration_s": 0.2, "trajectory.settle_s": 0.0,
                                   "sensor.seed": seed}), keep_timeseries=False).metrics
    out.append([m["engine"], m["tracking_error_rms"]])
print(json.dumps(out))
"""


def _python(env: dict[str, str]) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-c", _RUN], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, **env})  # fmt: skip


def _compiler() -> None:
    from shutil import which

    if which(os.environ.get("CC", "cc").split()[0]) is None:
        unavailable("no C compiler (cc)")


def test_two_processes_building_the_same_robot_at_once_share_one_sound_build(tmp_path: Path) -> None:
    """Both processes into one empty cache, their compiles overlapping (a compiler that takes 3 s
    more): both compile and say so on stderr, both run on the C engine with the same results, and
    the cache holds one complete library, no leftovers."""
    from shutil import which

    _compiler()
    slow = tmp_path / "slow-cc"
    slow.write_text(f'#!/bin/sh\nsleep 3\nexec {which(os.environ.get("CC", "cc").split()[0])} "$@"\n')
    slow.chmod(0o755)
    cache = tmp_path / "cache"
    procs = [_python({"DDROBOT_C_CACHE": str(cache), "CC": str(slow)}) for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    for proc, (_, stderr) in zip(procs, outs, strict=True):
        assert proc.returncode == 0, stderr
        assert stderr.count("ddrobot: compiling the C engine") == 1, stderr
    results = [json.loads(stdout.strip().splitlines()[-1]) for stdout, _ in outs]
    assert results[0] == results[1] and {engine for engine, _ in results[0]} == {"c"}
    entries = sorted(cache.iterdir())
    assert len(entries) == 1 and not entries[0].name.startswith("."), entries
    assert (entries[0] / "libddr.so").stat().st_size > 10_000
    again = _python({"DDROBOT_C_CACHE": str(cache), "CC": str(slow)})  # warm: no compile, same numbers
    stdout, stderr = again.communicate(timeout=300)
    assert (
        "compiling the C engine" not in stderr and json.loads(stdout.strip().splitlines()[-1]) == results[0]
    )


def test_without_a_c_compiler_every_run_falls_back_to_numba_announced_once(tmp_path: Path) -> None:
    proc = _python({"CC": "no-such-compiler-here", "DDROBOT_C_CACHE": str(tmp_path / "empty")})
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    notices = [line for line in stderr.splitlines() if "instead of the C engine" in line]
    assert len(notices) == 1 and "no-such-compiler-here" in notices[0], stderr
    assert {engine for engine, _ in json.loads(stdout.strip().splitlines()[-1])} == {"numba"}


def _eigenvalues(scenario: dict) -> np.ndarray:
    """Eigenvalues of the plant at its initial state (relaxed, at rest, no torque) from CasADi's
    automatic differentiation of the symbolic right-hand side, Coulomb slope included."""
    from ddrobot.engine.parameters import plant_parameters
    from ddrobot.engine.symbolic import plant_jacobians, plant_model
    from ddrobot.fast_loop import plant_kernel
    from ddrobot.moves import build_robot_move

    plant = build_plant(scenario)
    pk = plant_kernel(plant)
    theta0 = build_robot_move(scenario["trajectory"]).sample(np.zeros(1), plant.model).theta[0]
    y0 = plant.initial_state(theta0)
    jac = plant_jacobians(plant_model(pk, plant.n_states))
    a = np.array(jac(0.0, y0, np.zeros(plant.n), plant_parameters(pk))[0])
    return np.linalg.eigvals(a)


@pytest.mark.parametrize("path", [None, str(UR5)], ids=["paper arm", "ur5"])
def test_auto_substeps_follow_the_fastest_eigenvalue(path: str | None) -> None:
    """``auto`` picks ceil(|λ|max dt / REACH), λ from CasADi's Jacobian (to 1e-5 of the differences
    the choice uses); halving the friction's smoothing velocity doubles its slope and the count."""
    scenario = sc.load(path, {**SHORT, "sim.substeps": "auto"})
    dt = 1.0 / scenario["controller"]["rate_hz"]
    fastest = np.abs(_eigenvalues(scenario)).max()
    run = simulate(scenario, keep_timeseries=False).metrics["substeps"]
    got = abs(complex(run["fastest_eigenvalue_real_per_s"], run["fastest_eigenvalue_imag_per_s"]))
    assert got == pytest.approx(fastest, rel=1e-5)
    assert run["rule"] == "auto" and run["substeps"] == int(np.ceil(fastest * dt / rk4.REACH))
    assert run["h_lambda"] <= rk4.REACH
    stiffer = sc.resolve(
        scenario, {"plant.friction.smoothing": scenario["plant"]["friction"]["smoothing"] / 2}
    )
    twice = simulate(stiffer, keep_timeseries=False).metrics["substeps"]["substeps"]
    assert abs(twice - 2 * run["substeps"]) <= 1, (twice, run["substeps"])


def test_too_few_substeps_are_refused_naming_the_friction_term_or_the_mode() -> None:
    with pytest.raises(InputError, match=r"sim.substeps: 2 is not allowed.*Coulomb friction's smoothing on "
                                         r"motor 6.*needs at least \d+"):  # fmt: skip
        simulate(sc.load(str(UR5), {**SHORT, "sim.substeps": 2}))
    stiff = {**SHORT, "plant.friction.coulomb": 0.0, "plant.flex.frequency_hz": 60.0, "sim.substeps": 1}
    with pytest.raises(InputError, match=r"sim.substeps: 1 is not allowed.*a mode at \d+(\.\d+)? Hz"):
        simulate(sc.load(None, stiff))
    stable = simulate(sc.load(None, {**stiff, "sim.substeps": 2}), keep_timeseries=False).metrics
    assert not stable["diverged"] and stable["substeps"]["rule"] == "fixed"


@pytest.mark.parametrize("path", [str(Z_LIFT), str(UR5)], ids=["theta-r-z", "ur5"])
def test_the_c_engine_at_auto_substeps_is_within_1e_8_m_of_tight_dop853(path: str) -> None:
    """The tool frame (and the wafer on the θ-R-Z handler) within 1e-8 m of the readable loop under
    DOP853 at rtol 1e-10; a coarser fixed step is measurably worse (the check can fail)."""
    scenario = sc.load(path, {**IDEAL, **SHORT, "sim.substeps": "auto"})
    fast = simulate(scenario)
    ref = simulate(sc.resolve(scenario, TIGHT)).timeseries
    assert fast.metrics["engine"] == "c"

    def deviation(ts) -> float:
        return float(np.sqrt(sum((ts[f"tool_{x}"] - ref[f"tool_{x}"]) ** 2 for x in "xyz")).max())

    error = deviation(fast.timeseries)
    assert error <= 1e-8, error
    coarse = fast.metrics["substeps"]["substeps"] // 2  # still stable on these plants
    worse = deviation(simulate(sc.resolve(scenario, {"sim.substeps": coarse})).timeseries)
    assert worse > 1.5 * error, (worse, error)


def test_every_feedback_variant_runs_on_one_build() -> None:
    """The fed-back estimate is a runtime input: conventional and model correction share the C
    library (one structure key), and it acts (their torques differ)."""
    from ddrobot.engine.parameters import servo_structure
    from ddrobot.fast_loop import servo_kernel
    from ddrobot.simulation import build_robot, build_servo, engine_loop

    runs, keys, libraries = {}, set(), set()
    for variant in ("conventional", "model-correction"):
        scenario = sc.load(None, {**SHORT, "controller.feedback": variant})
        servo = build_servo(scenario, build_robot(scenario, controller=True))
        keys.add(repr(servo_structure(servo_kernel(servo, 2))))
        libraries.add(id(engine_loop(build_plant(scenario), servo, scenario).lib))
        runs[variant] = simulate(scenario, keep_timeseries=False).metrics
    assert len(keys) == 1 and len(libraries) == 1
    assert runs["conventional"]["rms_torque"] != runs["model-correction"]["rms_torque"]


def test_an_unwritable_cache_builds_in_a_temporary_folder_and_says_so(tmp_path: Path) -> None:
    """A cache folder that cannot be created (under /proc): the run still gets its C engine, built
    in a temporary folder, with one line on stderr naming the cache."""
    _compiler()
    if not Path("/proc").is_dir():
        unavailable("no /proc to make an uncreatable folder in")
    proc = _python({"DDROBOT_C_CACHE": "/proc/ddrobot-test-cache"})
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    assert "/proc/ddrobot-test-cache is not writable" in stderr and "building in" in stderr
    assert {engine for engine, _ in json.loads(stdout.strip().splitlines()[-1])} == {"c"}
