"""Parameter sweeps on Dask (issue 7): spec, resume, failures, a real multi-process cluster, physics."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from ddrobot import sweep
from ddrobot.errors import InputError
from ddrobot.scenario import EXPERIMENTS

# Cheap cases: a 20 mm radial move in 0.2 s, 0.1 s settling (unsaturated; ~0.5 s of one core each).
SHORT = {"trajectory.r_start": 0.45, "trajectory.r_end": 0.47, "trajectory.duration_s": 0.2,
         "trajectory.settle_s": 0.1}  # fmt: skip
TWELVE = {"set": SHORT, "grid": {"controller.feedback": ["conventional", "model-correction"],
                                 "plant.payload.mass": [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]}}  # fmt: skip


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@contextmanager
def dask_cluster(n_workers: int) -> Iterator[tuple[str, list[subprocess.Popen[bytes]]]]:
    """A real ``dask scheduler`` and ``dask worker`` processes (no nanny) on 127.0.0.1."""
    from distributed import Client

    address = f"tcp://127.0.0.1:{_free_port()}"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", address.rsplit(":", 1)[1], "--no-dashboard"], **quiet)]  # fmt: skip
    try:
        workers = [
            subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "distributed.cli.dask_worker",
                    address,
                    "--nthreads",
                    "1",
                    "--no-nanny",
                    "--no-dashboard",
                    "--host",
                    "127.0.0.1",
                ],
                **quiet,
            )  # fmt: skip
            for _ in range(n_workers)
        ]
        procs += workers
        with Client(address, timeout="60s") as client:
            client.wait_for_workers(n_workers, timeout=120)
        yield address, workers
    finally:
        for proc in reversed(procs):
            _stop(proc)


@pytest.fixture(scope="module")
def cluster() -> Iterator[str]:
    """A scheduler and two workers shared by the tests that do not kill workers."""
    with dask_cluster(2) as (address, _):
        yield address


def _files(out: Path) -> list[Path]:
    return sorted((out / "results").glob("*.parquet"))


# ----------------------------------------------------------------------------------------------- spec
def test_spec_expands_grid_zip_repeats_and_round_trips(tmp_path: Path) -> None:
    spec = sweep.load_spec({
        "set": SHORT,
        "grid": {"controller.feedback": ["conventional", "model-correction"]},
        "zip": {"plant.payload.mass": [0.0, 1.0], "plant.payload.inertia": [0.0, 5e-3]},
        "repeats": 3,
    })  # fmt: skip
    cases = spec.cases()
    assert len(cases) == 2 * 2 * 3
    assert spec.columns == [
        "controller.feedback", "plant.payload.mass", "plant.payload.inertia", "sensor.seed"
    ]  # fmt: skip
    assert spec.variants == ("controller.feedback",)
    assert [a.name for a in spec.parameter_axes] == ["plant.payload.mass"]
    assert sorted({c.params["sensor.seed"] for c in cases}) == [1, 2, 3]
    last = cases[-1]
    assert last.params == {"controller.feedback": "model-correction", "plant.payload.mass": 1.0,
                           "plant.payload.inertia": 5e-3, "sensor.seed": 3}  # fmt: skip
    assert last.scenario["trajectory"]["duration_s"] == SHORT["trajectory.duration_s"]
    # the written spec (base inlined) is a spec of the same cases
    (tmp_path / "spec.toml").write_text(spec.to_toml())
    again = sweep.load_spec(tmp_path / "spec.toml")
    assert [c.case_id for c in again.cases()] == [c.case_id for c in cases]


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"gird": {}}, "gird"),
        ({"grid": {"plant.payload.mass": 0.5}}, "grid.plant.payload.mass"),
        ({"zip": {"plant.payload.mass": [0.0, 1.0], "plant.payload.inertia": [0.0]}}, "zip"),
        ({"set": {"plant.payload.mass": 0.0}, "grid": {"plant.payload.mass": [0.0, 1.0]}}, "grid.plant"),
        ({"grid": {"plant.payload.mas": [0.0]}}, "plant.payload.mas"),
        ({"grid": {"plant.payload.mass": [0.5, 0.5]}}, "same scenario"),
        ({"grid": {"plant.payload.mass": [0.5]}, "summary": {"variants": ["sensor.seed"]}}, "variants"),
        ({"repeats": 0}, "repeats"),
        ({"base": "no_such_file.toml"}, "no_such_file"),
    ],
)
def test_spec_mistakes_are_input_errors(data: dict[str, Any], field: str) -> None:
    with pytest.raises(InputError, match=field):
        sweep.load_spec(data).cases()


def test_flatten_metrics_names_motors_and_modes() -> None:
    flat = sweep.flatten_metrics({
        "tracking_error_rms": [1.0, 2.0],
        "velocity_error_rms": {"synthetic": [3.0, 4.0]},
        "natural_frequencies_hz": {"free": [330.0, 455.0]},
        "settling_time_s": None,
    })  # fmt: skip
    assert flat["tracking_error_rms.m2"] == 2.0
    assert flat["velocity_error_rms.synthetic.m1"] == 3.0
    assert flat["natural_frequencies_hz.free.mode2"] == 455.0
    assert np.isnan(flat["settling_time_s"])


def test_cli_mistakes_exit_2(cli, tmp_path: Path) -> None:
    missing = cli("sweep", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o"))
    assert missing.returncode == 2 and "nope.toml" in missing.stderr
    assert len(missing.stderr.strip().splitlines()) == 1
    both = cli("sweep", str(EXPERIMENTS / "payload_sweep.toml"), "--out", str(tmp_path / "o"),
               "--workers", "2", "--scheduler", "tcp://127.0.0.1:1")  # fmt: skip
    assert both.returncode == 2 and "--scheduler" in both.stderr


# -------------------------------------------------------------------------------------------- running
def test_sweep_survives_a_killed_worker(tmp_path: Path) -> None:
    """A real scheduler + two worker processes; SIGKILL of one mid-sweep still gives all 12 rows."""
    out = tmp_path / "sweep"
    with dask_cluster(2) as (address, workers):
        result: dict[str, Any] = {}
        thread = threading.Thread(
            target=lambda: result.update(run=sweep.execute(TWELVE, out, scheduler=address, progress=False))
        )
        thread.start()
        deadline = time.monotonic() + 120
        while len(_files(out)) < 2 and time.monotonic() < deadline and thread.is_alive():
            time.sleep(0.02)
        done_at_kill = len(_files(out))
        os.kill(workers[0].pid, signal.SIGKILL)
        thread.join(timeout=300)
    assert 2 <= done_at_kill < 12, "the worker was not killed mid-sweep"
    assert workers[0].wait(timeout=10) == -signal.SIGKILL
    run = result["run"]
    assert run.ran == 12 and run.skipped == 0
    assert len(run.table) == 12 and run.table["case_id"].is_unique
    assert (run.table["status"] == "ok").all()
    assert (out / "summary.html").is_file() and (out / "spec.toml").is_file()


def test_interrupted_sweep_resumes_without_duplicates(cli, tmp_path: Path) -> None:
    """Ctrl-C of ``ddrobot sweep`` (embedded LocalCluster) keeps the finished rows; a rerun runs the rest."""
    spec = tmp_path / "twelve.toml"
    spec.write_text(
        f'base = "{EXPERIMENTS / "paper_radial_move.toml"}"\n[set]\n'
        + "".join(f'"{k}" = {v}\n' for k, v in SHORT.items())
        + '[grid]\n"controller.feedback" = ["conventional", "model-correction"]\n'
        + '"plant.payload.mass" = [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]\n'
    )
    out = tmp_path / "sweep"
    args = [sys.executable, "-m", "ddrobot.cli", "sweep", str(spec), "--out", str(out), "--workers", "2"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)  # fmt: skip
    deadline = time.monotonic() + 120
    while len(_files(out)) < 3 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C does: the whole foreground process group
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    finished = len(_files(out))
    assert 3 <= finished < 12, "the sweep was not interrupted mid-way"

    rerun = cli("sweep", str(spec), "--out", str(out), "--workers", "2")
    assert rerun.returncode == 0, rerun.stderr
    assert f"12 cases: {12 - finished} ran" in rerun.stdout
    assert f"{finished} skipped as already done" in rerun.stdout
    table = sweep.load_results(out)
    assert len(table) == 12 and table["case_id"].is_unique and len(_files(out)) == 12
    assert (table["status"] == "ok").all()


def test_diverged_cases_are_recorded_and_bad_values_refused_up_front(cluster: str, tmp_path: Path) -> None:
    """A diverging case and a scipy run that gives up get their status and message; the others
    still run. A value outside its range stops the sweep before any case runs. (A case that raises
    on the worker becomes a "failed" row: tests/test_reliability_runs.py.)"""
    spec = {"set": SHORT, "zip": {"sim.max_velocity": [100.0, 0.2, 100.0],
                                  "sim.integrator": ["rk4", "rk4", "RK45"],
                                  "plant.current_loop_lag_s": [0.0, 0.0, 1e-9]}}  # fmt: skip
    out = tmp_path / "sweep"
    run = sweep.execute(spec, out, scheduler=cluster, progress=False)
    assert list(run.table["status"]) == ["ok", "diverged", "diverged"]
    assert all(m.startswith("diverged at") for m in run.table["message"].iloc[1:])
    assert run.table["tracking_error_rms.m1"].notna().all()
    assert "did not finish ok" in (out / "summary.html").read_text()
    pd.testing.assert_frame_equal(run.table, sweep.load_results(out))  # the rows kept = the files
    again = sweep.execute(spec, out, scheduler=cluster, progress=False)
    assert (again.ran, again.skipped) == (0, 3) and len(again.table) == 3
    pd.testing.assert_frame_equal(again.table, run.table)
    bad = {"set": SHORT, "zip": {"plant.friction.smoothing": [0.05, -1.0]}}
    with pytest.raises(InputError, match="plant.friction.smoothing"):
        sweep.execute(bad, tmp_path / "bad", scheduler=cluster, progress=False)
    assert not (tmp_path / "bad" / "results").exists()


def test_payload_sweep_physics(cluster: str, tmp_path: Path) -> None:
    """experiments/payload_sweep.toml: model correction's error grows with the unmodeled payload and
    stays below the conventional loop's at every payload."""
    table = sweep.run_sweep(EXPERIMENTS / "payload_sweep.toml", tmp_path / "payload", scheduler=cluster,
                            progress=False)  # fmt: skip
    assert (table["status"] == "ok").all()
    for motor in ("m1", "m2"):
        error = table.pivot_table(
            index="plant.payload.mass", columns="controller.feedback", values=f"tracking_error_rms.{motor}"
        ).sort_index()
        correction, conventional = error["model-correction"], error["conventional"]
        assert correction.is_monotonic_increasing and correction.iloc[-1] > 1.5 * correction.iloc[0], error
        assert (correction < conventional).all(), error


def test_plateau_is_where_each_further_step_gains_less_than_ten_percent() -> None:
    from ddrobot.sweep_report import plateau

    halving = pd.Series([10.0, 5.0, 2.5, 2.4, 2.39], index=[1, 4, 16, 64, 256])
    assert plateau(halving) == 16
    assert plateau(pd.Series([8.0, 4.0, 2.0, 1.0], index=[1, 2, 3, 4])) is None  # still improving
    assert plateau(pd.Series([1.0, 1.0, 0.99], index=[1, 2, 3])) == 1  # flat from the start
    assert plateau(pd.Series([3.0, 1.0, 2.0], index=[3, 1, 2])) == 1  # sorted by the parameter first


def test_encoder_sweep_spec_resolves() -> None:
    spec = sweep.load_spec(EXPERIMENTS / "encoder_sweep.toml")
    cases = spec.cases()
    assert len(cases) == 15 and [a.name for a in spec.parameter_axes] == ["sensor.counts_per_rev"]
    assert {c.scenario["sensor"]["counts_per_rev"] for c in cases} == {2**k for k in (14, 16, 18, 20, 22)}
