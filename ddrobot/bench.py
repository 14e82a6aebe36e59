"""``ddrobot bench``: the performance figures (timings go here, never in tests)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ddrobot import scenario as sc
from ddrobot.simulation import build_plant, build_robot, build_servo, simulate

INTEGRATOR_CANDIDATES = (("ode:dop853", 1e-6, 1e-8), ("ode:dopri5", 1e-6, 1e-8), ("RK45", 1e-6, 1e-8),
                         ("LSODA", 1e-6, 1e-8))  # fmt: skip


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


def run_bench(integrators: bool = True) -> dict[str, Any]:
    """Measure model, plant, controller and whole-run costs on the paper scenario."""
    scenario = sc.load()
    robot = build_robot(scenario, controller=False)
    plant = build_plant(scenario)
    servo = build_servo(scenario, build_robot(scenario, controller=True))
    theta = robot.inverse_kinematics(0.45, 0.0)
    dtheta = np.array([0.8, -0.6])
    y = plant.initial_state(theta)
    y[4:8] = [0.8, -0.6, 0.8, -0.6]
    tau = np.array([1.0, -0.5])
    state = servo.reset(theta)
    zero = np.zeros(2)
    out: dict[str, Any] = {
        "mass_matrix_plus_bias_us": per_call_us(
            lambda: (robot.mass_matrix(theta), robot.bias(theta, dtheta))
        ),
        "dynamics_us": per_call_us(lambda: robot.dynamics(theta, dtheta)),
        "plant_rhs_us": per_call_us(lambda: plant.rhs(0.1, y, tau)),
        "servo_tick_us": per_call_us(lambda: servo.step(state, theta, theta, zero, zero)),
    }
    result = simulate(scenario)
    out["paper_run"] = {
        "integrator": scenario["sim"]["integrator"],
        "wall_time_s": result.metrics["wall_time_s"],
        "sim_time_s": result.metrics["sim_time_s"],
        "real_time_factor": result.metrics["real_time_factor"],
        "us_per_tick": 1e6 * result.metrics["wall_time_s"] / len(result.timeseries),
        "rhs_per_tick": result.metrics["rhs_evaluations_per_tick"],
    }
    if integrators:
        out["integrators"] = []
        for method, rtol, atol in INTEGRATOR_CANDIDATES:
            s = sc.resolve(scenario, {"sim.integrator": method, "sim.rtol": rtol, "sim.atol": atol})
            m = simulate(s).metrics
            out["integrators"].append({
                "integrator": method, "rtol": rtol, "atol": atol, "wall_time_s": m["wall_time_s"],
                "real_time_factor": m["real_time_factor"], "rhs_per_tick": m["rhs_evaluations_per_tick"],
            })  # fmt: skip
    return out
