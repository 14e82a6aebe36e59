"""``ddrobot bench``: the performance figures (timings go here, never in tests).

Everything is measured in one process, side by side, on the paper scenario: the generated C loop
(the default: RK4 with the substeps ``auto`` picks; the numba kernels beside it) against scipy's
``ode:dop853`` at rtol 1e-6 on the readable loop, accuracy against ``ode:dop853`` at rtol 1e-10
with an ideal encoder (with the quantized one a 1e-10 rad difference flips a count), per robot
the C and numba engines, the substeps chosen and the C engine's cold build, sweeps on an
embedded Dask cluster with its start-up included, scaling with duration and number of cases,
peak memory and compile time.
Each figure is ``{"value": …, "unit": …}``; ``--quick`` measures the cheap ones only (CI).
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from ddrobot import scenario as sc
from ddrobot.errors import InputError
from ddrobot.simulation import build_plant, build_robot, build_servo, simulate

__all__ = ["environment", "figure", "render", "run_bench", "sweep_figure"]

IDEAL_ENCODER = {"sensor.counts_per_rev": 0, "sensor.noise_counts": 0.0}
SCIPY = {"sim.integrator": "ode:dop853", "sim.rtol": 1e-6, "sim.atol": 1e-8}
REFERENCE = {"sim.integrator": "ode:dop853", "sim.rtol": 1e-10, "sim.atol": 1e-12}
SWEEP_REPEATS = 8  # repeats (seeds) of the shipped sweep specs in the sweep figures


def figure(value: float | int | None, unit: str) -> dict[str, Any]:
    """One benchmark figure with its unit."""
    return {"value": value, "unit": unit}


def per_call_us(fn: Callable[[], Any], seconds: float = 0.3) -> float:
    """Best-of-5 mean time of one call, µs."""
    n = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        if time.perf_counter() - t0 > seconds / 5:
            break
        n *= 2
    best = np.inf
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return 1e6 * best


def best_wall(scenario: dict[str, Any], repeats: int) -> tuple[float, dict[str, Any]]:
    """Best wall time (s) of ``repeats`` runs and the metrics of the last."""
    best, metrics = np.inf, {}
    for _ in range(repeats):
        t0 = time.perf_counter()
        metrics = simulate(scenario).metrics
        best = min(best, time.perf_counter() - t0)
    return best, metrics


def environment() -> dict[str, Any]:
    """Machine and versions the figures were taken on."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    versions = {"python": platform.python_version()}
    for name, dist in (("numpy", "numpy"), ("scipy", "scipy"), ("numba", "numba"), ("pinocchio", "pin"),
                       ("dask", "dask")):  # fmt: skip
        try:
            versions[name] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return {"cores": os.cpu_count(), "cpu": cpu, "versions": versions}


def _components(scenario: dict[str, Any]) -> dict[str, Any]:
    robot = build_robot(scenario, controller=False)
    plant = build_plant(scenario)
    servo = build_servo(scenario, build_robot(scenario, controller=True))
    theta = robot.inverse_kinematics(0.45, 0.0)
    dtheta = np.array([0.8, -0.6])
    y = plant.initial_state(theta)
    y[4:8] = [0.8, -0.6, 0.8, -0.6]
    tau, zero = np.array([1.0, -0.5]), np.zeros(2)
    state = servo.reset(theta)
    return {
        "pinocchio_mass_matrix_plus_bias": figure(
            per_call_us(lambda: (robot.mass_matrix(theta), robot.bias(theta, dtheta))), "us"
        ),
        "pinocchio_dynamics": figure(per_call_us(lambda: robot.dynamics(theta, dtheta)), "us"),
        "python_plant_rhs": figure(per_call_us(lambda: plant.rhs(0.1, y, tau)), "us"),
        "python_servo_tick": figure(per_call_us(lambda: servo.step(state, theta, theta, zero, zero)), "us"),
    }


def _single_run(paper: dict[str, Any], quick: bool) -> dict[str, Any]:
    wall, metrics = best_wall(paper, 3 if quick else 7)
    sim_time = metrics["sim_time_s"]
    ticks = int(round(sim_time * paper["controller"]["rate_hz"])) + 1
    out: dict[str, Any] = {
        "engine": metrics["engine"],
        "integrator": f"{paper['sim']['integrator']} x{metrics['substeps']['substeps']} "
        f"({metrics['substeps']['rule']})",
        "wall_time_s": figure(wall, "s"),
        "sim_time_s": figure(sim_time, "s"),
        "real_time_factor": figure(sim_time / wall, "x"),
        "us_per_tick": figure(1e6 * wall / ticks, "us"),
        "rhs_per_tick": figure(metrics["rhs_evaluations_per_tick"], "1"),
    }
    if quick:
        return out
    readable = sc.resolve(paper, {"sim.engine": "python"})
    out["python_rk4_wall_time_s"] = figure(best_wall(readable, 1)[0], "s")
    ideal = sc.resolve(paper, IDEAL_ENCODER)
    fast = simulate(ideal)
    ref = simulate(sc.resolve(ideal, REFERENCE))
    a, b = fast.timeseries, ref.timeseries
    wafer = np.hypot(a["wafer_x"] - b["wafer_x"], a["wafer_y"] - b["wafer_y"]).max()
    tracking = max(np.abs(a[f"theta_rotor.{m}"] - b[f"theta_rotor.{m}"]).max() for m in ("m1", "m2"))
    rms = np.array(fast.metrics["tracking_error_rms"]) / np.array(ref.metrics["tracking_error_rms"]) - 1
    out["max_wafer_deviation_m"] = figure(float(wafer), "m")
    out["max_tracking_deviation_rad"] = figure(float(tracking), "rad")
    out["tracking_rms_change"] = figure(float(np.abs(rms).max()), "1")
    out["reference"] = "ode:dop853 rtol 1e-10 atol 1e-12, ideal encoder"
    return out


ROBOTS = {  # name: the experiment it is timed on (experiments/)
    "wafer_handler": "paper_radial_move.toml",
    "theta_r_z": "z_lift_move.toml",
    "ur5": "ur5_joint_move.toml",
    "panda": "panda_cartesian_move.toml",
    "xarm7": "xarm7_joint_move.toml",
}
ENGINES = ("c", "numba")  # timed side by side, alternating, in one process
_CHILD_BUILD = """
import json, time
from ddrobot import scenario as sc
from ddrobot.errors import InputError
from ddrobot.simulation import build_plant, build_robot, build_servo, engine_loop
s = sc.load({path!r})
plant, servo = build_plant(s), build_servo(s, build_robot(s, controller=True))
t0 = time.perf_counter()
engine_loop(plant, servo, s)
print(json.dumps({{"build_s": time.perf_counter() - t0}}))
"""


def _robot_figures(quick: bool) -> dict[str, Any]:
    """Per robot (:data:`ROBOTS`): the real-time factor of a whole run (model correction) on each
    engine of :data:`ENGINES`, best of 3 taken in alternation, with the loop's own share and its
    cost per tick; the substeps ``auto`` chose; unless ``quick``, the cold build of the C engine
    (a fresh process and an empty cache) and the deviation of the tool frame, the wafer and the
    rotors from ``ode:dop853`` at rtol 1e-10 with ideal encoders, at those substeps."""
    out: dict[str, Any] = {}
    for name, file in ROBOTS.items():
        path = sc.EXPERIMENTS / file
        if not path.is_file():
            continue
        try:
            scenario = sc.resolve(sc.load(path), {"sim.substeps": "auto"})
            for engine in ENGINES:  # warm: the first call builds the trees and the library
                simulate(sc.resolve(scenario, {"sim.engine": engine, "trajectory.settle_s": 0.0}))
        except InputError as exc:  # a robot its defaults cannot simulate: said, not raised
            out[name] = {"experiment": f"experiments/{file}", "refused": str(exc)}
            continue
        runs: dict[str, list[dict[str, Any]]] = {engine: [] for engine in ENGINES}
        for _ in range(3):
            for engine in ENGINES:
                t0 = time.perf_counter()
                run = simulate(sc.resolve(scenario, {"sim.engine": engine}), keep_timeseries=False)
                runs[engine].append({**run.metrics, "wall": time.perf_counter() - t0})
        best = {engine: min(r, key=lambda m: m["wall"]) for engine, r in runs.items()}
        first = best[ENGINES[0]]
        ticks = int(round(first["sim_time_s"] * scenario["controller"]["rate_hz"])) + 1
        entry: dict[str, Any] = {
            "experiment": f"experiments/{file}",
            "motors": len(first["tracking_error_rms"]),
            "substeps_auto": figure(first["substeps"]["substeps"], "1"),
            "h_lambda": figure(first["substeps"]["h_lambda"], "1"),
        }
        for engine, m in best.items():
            entry[engine] = {
                "real_time_factor": figure(m["sim_time_s"] / m["wall"], "x"),
                "loop_real_time_factor": figure(m["sim_time_s"] / m["loop_wall_time_s"], "x"),
                "loop_us_per_tick": figure(1e6 * m["loop_wall_time_s"] / ticks, "us"),
                "python_around_the_loop_ms": figure(1e3 * (m["wall"] - m["loop_wall_time_s"]), "ms"),
            }
        entry["c_over_numba"] = figure(best["numba"]["wall"] / best["c"]["wall"], "x")
        if not quick:
            with tempfile.TemporaryDirectory() as cache:
                entry["cold_build_s"] = figure(
                    _child(_CHILD_BUILD.format(path=str(path)), {"DDROBOT_C_CACHE": cache})["build_s"], "s"
                )
            ideal = sc.resolve(scenario, IDEAL_ENCODER)
            a = simulate(ideal).timeseries
            b = simulate(sc.resolve(ideal, REFERENCE)).timeseries
            tool = np.sqrt(sum((a[f"tool_{x}"] - b[f"tool_{x}"]) ** 2 for x in "xyz")).max()
            if "wafer_x" in a:
                tool = max(tool, np.hypot(a["wafer_x"] - b["wafer_x"], a["wafer_y"] - b["wafer_y"]).max())
            rotors = [c for c in a.columns if c.startswith("theta_rotor.")]
            entry["max_tool_deviation_m"] = figure(float(tool), "m")
            rotor = max(np.abs(a[c] - b[c]).max() for c in rotors)
            entry["max_rotor_deviation"] = figure(float(rotor), "rad or m")
        out[name] = entry
    return out


def _scipy_run(paper: dict[str, Any]) -> dict[str, Any]:
    wall, metrics = best_wall(sc.resolve(paper, SCIPY), 1)
    return {
        "integrator": "ode:dop853 rtol 1e-6 (python engine)",
        "wall_time_s": figure(wall, "s"),
        "real_time_factor": figure(metrics["sim_time_s"] / wall, "x"),
        "rhs_per_tick": figure(metrics["rhs_evaluations_per_tick"], "1"),
    }


SWEEPS = {"same_arm": "observer_filter_sweep.toml", "payload": "payload_sweep.toml"}  # experiments/


def _sweep_figures(workers: int) -> dict[str, Any]:
    """Each shipped sweep (:data:`SWEEPS`, :data:`SWEEP_REPEATS` repeats) in a fresh process, as
    a user's ``ddrobot sweep`` starts: :func:`sweep_figure`."""
    out: dict[str, Any] = {"workers": workers, "repeats": SWEEP_REPEATS}
    for name, spec_file in SWEEPS.items():
        out[name] = _child(_CHILD_SWEEP.format(spec=spec_file, workers=workers))
    return out


_CHILD_SWEEP = """
import json
from ddrobot import bench
print(json.dumps(bench.sweep_figure({spec!r}, {workers})))
"""


def sweep_figure(spec_file: str, workers: int) -> dict[str, Any]:
    """A shipped sweep on an embedded cluster of ``workers``, run in this process: its rate with
    the start-up and the summary included and in the steady state, and each as an efficiency: the
    rate over ``workers`` × the real-time factor of a single paper run measured here first (best
    of 3; 1 = every worker simulating as fast as one run alone)."""
    from ddrobot.sweep import execute, load_spec

    paper = sc.load()
    simulate(paper)  # the kernels loaded, the first run's set-up paid
    single_rtf = _single_run(paper, quick=True)["real_time_factor"]["value"]
    spec = dataclasses.replace(load_spec(sc.EXPERIMENTS / spec_file), repeats=SWEEP_REPEATS)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run = execute(spec, tmp, workers=workers, progress=False)
        wall = time.perf_counter() - t0
    sim = float(run.table["sim_time_s"].sum())
    return {
        "spec": spec_file,
        "cases": len(run.table),
        "single_run_real_time_factor": figure(single_rtf, "x"),
        "wall_time_s": figure(wall, "s"),
        "sim_seconds_per_wall_second": figure(sim / wall, "s/s"),
        "steady_sim_seconds_per_wall_second": figure(sim / run.elapsed_s, "s/s"),
        "efficiency": figure(sim / wall / (workers * single_rtf), "1"),
        "steady_efficiency": figure(sim / run.elapsed_s / (workers * single_rtf), "1"),
        "worker_peak_rss_mb": figure(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024, "MB"),
    }


def _scaling(paper: dict[str, Any]) -> dict[str, Any]:
    """Log-log slope of wall time against simulated duration and against the number of cases."""
    durations = (0.5, 1.0, 3.0)
    walls = []
    move, settle = paper["trajectory"]["duration_s"], paper["trajectory"]["settle_s"]
    for f in durations:  # the move and its settle both stretched by f
        s = sc.resolve(paper, {"trajectory.duration_s": f * move, "trajectory.settle_s": f * settle})
        walls.append(best_wall(s, 3)[0])
    duration_exp = float(np.polyfit(np.log(durations), np.log(walls), 1)[0])
    counts, case_walls = (1, 2, 4), []
    for n in counts:
        t0 = time.perf_counter()
        for i in range(n):
            simulate(sc.resolve(paper, {"sensor.seed": 100 + i}))
        case_walls.append(time.perf_counter() - t0)
    cases_exp = float(np.polyfit(np.log(counts), np.log(case_walls), 1)[0])
    return {
        "duration_exponent": figure(duration_exp, "1"),
        "duration_walls_s": figure([float(w) for w in walls], "s"),
        "cases_exponent": figure(cases_exp, "1"),
        "cases_walls_s": figure([float(w) for w in case_walls], "s"),
    }


def _child(code: str, env: dict[str, str] | None = None, cwd: Path | None = None) -> dict[str, Any]:
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env={**os.environ, **(env or {})},
        timeout=900, check=True, cwd=cwd,
    )  # fmt: skip
    return json.loads(proc.stdout.strip().splitlines()[-1])


_CHILD_RUN = """
import json, resource, time
t0 = time.perf_counter()
from ddrobot import scenario as sc
from ddrobot.errors import InputError
from ddrobot.simulation import compile_kernels
ready = compile_kernels()
from ddrobot.simulation import simulate
simulate(sc.load())
print(json.dumps({"compile_s": ready, "start_s": time.perf_counter() - t0,
                  "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def _simulate_cli(env: dict[str, str]) -> float:
    """Wall time (s) of a whole ``ddrobot simulate`` process of the paper move into a temporary
    folder, as a user starts it."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "ddrobot.cli", "simulate", "--out", f"{tmp}/run"],
                       capture_output=True, check=True, timeout=900, env={**os.environ, **env})  # fmt: skip
        return time.perf_counter() - t0


def _process_figures() -> dict[str, Any]:
    """Compile time from an empty numba cache, cached start-up and peak memory of a fresh process;
    a whole ``ddrobot simulate`` warm (best of 3) and with an empty C engine cache (its build)."""
    with tempfile.TemporaryDirectory() as cache:
        cold = _child(_CHILD_RUN, {"NUMBA_CACHE_DIR": cache})
    warm = _child(_CHILD_RUN)
    warm_cli = min(_simulate_cli({}) for _ in range(3))
    with tempfile.TemporaryDirectory() as cache:
        cold_cli = _simulate_cli({"DDROBOT_C_CACHE": cache})
    return {
        "first_compile_s": figure(cold["compile_s"], "s"),
        "cached_start_s": figure(warm["compile_s"], "s"),
        "process_start_to_first_run_s": figure(warm["start_s"], "s"),
        "single_run_mb": figure(warm["rss_mb"], "MB"),
        "simulate_cli_warm_s": figure(warm_cli, "s"),
        "simulate_cli_empty_c_cache_s": figure(cold_cli, "s"),
        "simulate_cli_cold_extra_s": figure(cold_cli - warm_cli, "s"),
    }


TUNE_TRIALS = 12  # per variant: a short run of experiments/robust_tuning.toml


def _tune_figures(workers: int) -> dict[str, Any]:
    """Trials per second of ``ddrobot tune`` on the shipped spec (its three variants, 18 plant
    cases), start-up and outputs included, and in the steady state. The bench runs it in a fresh
    process (:data:`_CHILD_TUNE`), as a user's ``ddrobot tune`` starts, and as the baseline's."""
    from ddrobot.tune import execute

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run = execute(sc.EXPERIMENTS / "robust_tuning.toml", tmp, workers=workers, trials=TUNE_TRIALS,
                      progress=False)  # fmt: skip
        wall = time.perf_counter() - t0
    return {
        "spec": "robust_tuning.toml",
        "workers": workers,
        "trials": run.evaluated,
        "wall_time_s": figure(wall, "s"),
        "trials_per_second": figure(run.evaluated / wall, "1/s"),
        "steady_trials_per_second": figure(run.evaluated / run.elapsed_s, "1/s"),
    }


BASELINE = "645e6af"  # the engine before sweeps and tuning ran at the kernels' speed (issue 24)
_CHILD_TUNE = """
import json
from ddrobot import bench
from ddrobot.simulation import compile_kernels
compile_kernels()
print(json.dumps(bench._tune_figures({workers})))
"""


def _tune_baseline(workers: int) -> dict[str, Any] | None:
    """:func:`_tune_figures` of the :data:`BASELINE` commit, rerun in a child process from this
    clone's git history (None without it). Its sources go to a fixed folder in the temporary
    directory, so numba's cache of them outlives the run (the first one compiles, a minute)."""
    root = Path(__file__).resolve().parent.parent
    tree = Path(tempfile.gettempdir()) / f"ddrobot-bench-baseline-{BASELINE}"
    try:
        if not (tree / "ddrobot" / "bench.py").is_file():
            archive = subprocess.run(["git", "-C", str(root), "archive", BASELINE], capture_output=True,
                                     check=True, timeout=60).stdout  # fmt: skip
            tree.mkdir(parents=True, exist_ok=True)
            subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return None
    return _child(_CHILD_TUNE.format(workers=workers), {"PYTHONPATH": str(tree)}, cwd=tree)


def run_bench(quick: bool = False, workers: int = 2) -> dict[str, Any]:
    """Measure the paper scenario's loop, sweeps and scaling (``quick``: the cheap figures)."""
    paper = sc.load()
    simulate(paper)  # compile or load the kernels before timing anything
    out: dict[str, Any] = {"environment": environment(), "components": _components(paper)}
    out["single_run"] = _single_run(paper, quick)
    out["robots"] = _robot_figures(quick)
    out["c_servo"] = _c_servo_figures()
    if quick:
        return out
    out["scipy_run"] = _scipy_run(paper)
    out["speedup_vs_scipy"] = figure(
        out["scipy_run"]["wall_time_s"]["value"] / out["single_run"]["wall_time_s"]["value"], "x"
    )
    out["scaling"] = _scaling(paper)
    process = _process_figures()
    out["first_compile_s"] = process.pop("first_compile_s")
    t0 = time.perf_counter()
    out["sweep"] = _sweep_figures(workers)
    sweep_wall = time.perf_counter() - t0
    children = max(out["sweep"][name]["worker_peak_rss_mb"]["value"] for name in SWEEPS)
    out["peak_rss_mb"] = {
        "single_run": process.pop("single_run_mb"),
        "sweep_worker": figure(children, "MB"),
        "bench_process": figure(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "MB"),
    }
    out["start_up"] = process
    out["reproduce"] = _reproduce_figures()
    out["sweep"]["bench_wall_s"] = figure(sweep_wall, "s")
    out["tune"] = _child(_CHILD_TUNE.format(workers=workers))  # a fresh process, as the baseline's
    baseline = _tune_baseline(workers)
    if baseline is not None:
        kept = ("wall_time_s", "trials_per_second")
        out["tune"]["baseline"] = {"commit": BASELINE, **{k: baseline[k] for k in kept}}
        out["tune"]["speedup_vs_baseline"] = figure(
            out["tune"]["trials_per_second"]["value"] / baseline["trials_per_second"]["value"], "x"
        )
    return out


def _c_servo_figures() -> dict[str, Any]:
    """The exported C servo (``ddrobot export``, -O2): median step time over 1e5 calls and the
    state's size, against the servo period, on the paper arm and the θ-R-Z handler (each compile
    ≈ 1 s once, then cached); a missing C compiler is reported, not raised."""
    from ddrobot.export import step_cost

    robots = {"paper_arm": sc.load(), "z_lift": sc.load(str(sc.EXPERIMENTS / "z_lift_move.toml"))}
    out: dict[str, Any] = {}
    for name, scenario in robots.items():
        try:
            cost = step_cost(scenario, build_servo(scenario, build_robot(scenario, controller=True)))
        except InputError as exc:
            return {"skipped": str(exc)}
        out[name] = {"step_us": figure(cost["step_us"], "µs"),
                     "state_bytes": figure(cost["state_bytes"], "B"),
                     "period_us": figure(cost["period_us"], "µs"),
                     "share_of_period": figure(cost["share_of_period"], "1")}  # fmt: skip
    return out


def _reproduce_figures() -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "ddrobot.cli", "reproduce", "--out", tmp], capture_output=True, check=True,
            timeout=1800,
        )  # fmt: skip
        wall = time.perf_counter() - t0
    return {"wall_time_s": figure(wall, "s"), "command": "ddrobot reproduce (fresh process)"}


def render(figures: dict[str, Any]) -> str:
    """The figures as the CLI prints them: one line each, nested keys joined by dots."""
    lines: list[str] = []

    def walk(prefix: str, node: Any) -> None:
        if isinstance(node, dict) and set(node) == {"value", "unit"}:
            value = node["value"]
            text = ", ".join(f"{v:.4g}" for v in value) if isinstance(value, list) else f"{value:.4g}"
            lines.append(f"{prefix:<52} {text} {node['unit']}")
        elif isinstance(node, dict):
            for key, child in node.items():
                walk(f"{prefix}.{key}" if prefix else key, child)
        else:
            lines.append(f"{prefix:<52} {node}")

    walk("", figures)
    return "\n".join(lines)
