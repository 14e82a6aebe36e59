"""Runs that must end, be reproducible and leave nothing that looks complete when they cannot finish.

* The same scenario and seed give bit-identical ``timeseries.parquet`` and metrics (wall-clock keys
  aside) across two ``simulate`` processes, and the same metrics from a sweep worker's
  :func:`ddrobot.sweep.run_case`.
* A stiff or diverging plant on a scipy integrator ends within a bounded number of right-hand sides
  per servo period, reported as diverged (a sweep records it per case).
* An output folder that cannot be written (not a folder, a full disk) is one line and exit 2.
* SIGTERM/SIGINT during ``simulate``, ``reproduce`` and ``sweep``: exit 143/130, no file that looks
  complete, and a rerun of the sweep resumes.
"""

from __future__ import annotations

import errno
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from ci_tools import unavailable

from ddrobot import cli, sweep
from ddrobot import scenario as sc
from ddrobot.integrate import INTEGRATORS, MAX_EVALUATIONS, IntegrationError, Stepper
from ddrobot.simulation import simulate
from ddrobot.urdf_io import read_urdf_text

TIMING = ("wall_time_s", "loop_wall_time_s", "real_time_factor")
SHORT = {"trajectory.duration_s": 0.05, "trajectory.settle_s": 0.0}
CASE = {"trajectory.duration_s": 0.1, "trajectory.settle_s": 0.05, "sensor.seed": 7}  # noise on


def _sets(overrides: dict[str, Any]) -> list[str]:
    return [a for k, v in overrides.items() for a in ("--set", f"{k}={json.dumps(v)}")]


def _popen(*args: str, **kwargs: Any) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "ddrobot.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kwargs)  # fmt: skip


def _same(a: Any, b: Any) -> bool:
    """Equal, NaN equal to NaN (bit-identical floats compare equal)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


# -------------------------------------------------------------------------------- reproducibility
def test_same_scenario_and_seed_give_bit_identical_results(tmp_path: Path) -> None:
    """Two ``simulate`` processes and a sweep worker's run_case of the same case agree exactly."""
    procs = [_popen("simulate", *_sets(CASE), "--out", str(tmp_path / f"run{i}"), "--json") for i in (1, 2)]
    for proc in procs:
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err
    one, two = tmp_path / "run1", tmp_path / "run2"
    assert (one / "timeseries.parquet").read_bytes() == (two / "timeseries.parquet").read_bytes()
    assert (one / "scenario.toml").read_bytes() == (two / "scenario.toml").read_bytes()
    metrics = [json.loads((p / "metrics.json").read_text()) for p in (one, two)]
    for m in metrics:
        for key in TIMING:
            m.pop(key)
    assert metrics[0] == metrics[1]
    assert metrics[0]["sim_time_s"] > 0.1 and not metrics[0]["diverged"]

    # the same case as a sweep worker runs it (metrics only, URDF as text)
    scenario = sc.load(None, [f"{k}={json.dumps(v)}" for k, v in CASE.items()])
    row = sweep.run_case(scenario, read_urdf_text(scenario["robot"]["urdf"])[0])
    assert row["status"] == "ok", row
    flat = sweep.flatten_metrics({k: v for k, v in metrics[0].items() if k != "schema"})
    worker = {k: v for k, v in row["metrics"].items() if k not in TIMING}
    assert set(worker) == set(flat)
    different = [k for k in flat if not _same(flat[k], worker[k])]
    assert different == [], {k: (flat[k], worker[k]) for k in different}


def test_simulate_twice_in_one_process_is_bit_identical() -> None:
    scenario = sc.resolve({}, {**CASE, "sensor.seed": 11})
    first, second = simulate(scenario), simulate(scenario)
    assert first.timeseries.equals(second.timeseries)
    np.testing.assert_array_equal(first.timeseries.to_numpy(), second.timeseries.to_numpy())
    strip = [{k: v for k, v in r.metrics.items() if k not in TIMING} for r in (first, second)]
    assert json.dumps(strip[0], sort_keys=True) == json.dumps(strip[1], sort_keys=True)


# ---------------------------------------------------------------------------- bounded integration
@pytest.mark.parametrize("method", [m for m in INTEGRATORS if m != "rk4"])
def test_every_scipy_integrator_gives_up_on_a_blow_up(method: str) -> None:
    """y' = y² blows up at t = 1: each method stops within its right-hand-side budget."""
    stepper = Stepper(lambda t, y, u: y**2, method, 1e-6, 1e-9, max_evaluations=500)
    with pytest.raises(IntegrationError):
        stepper.step(0.0, np.array([1.0]), np.zeros(0), 2.0)
    assert stepper.evaluations <= 4 * 500  # ode's Fortran methods stop by nsteps, a step costs a few


@pytest.mark.parametrize("method", ["RK45", "ode:dop853"])
def test_a_stiff_plant_on_an_explicit_scipy_method_ends_as_diverged(method: str) -> None:
    """A 1 ns current loop makes the plant stiff: explicit adaptive steps shrink without end (RK45
    ran for hours before the cap); now the first servo period gives up and the run is diverged."""
    scenario = sc.resolve({}, {**SHORT, "sim.integrator": method, "plant.current_loop_lag_s": 1e-9})
    t0 = time.perf_counter()
    metrics = simulate(scenario, keep_timeseries=False).metrics
    assert time.perf_counter() - t0 < 30
    assert metrics["diverged"] and metrics["diverged_at_s"] == pytest.approx(1 / 2000)
    assert metrics["rhs_evaluations_per_tick"] <= 1.1 * MAX_EVALUATIONS  # ode: nsteps x evaluations per step


def test_a_sweep_worker_records_the_stiff_case_per_case() -> None:
    stiff = sc.resolve({}, {**SHORT, "sim.integrator": "RK45", "plant.current_loop_lag_s": 1e-9})
    fine = sc.resolve({}, SHORT)
    urdf = read_urdf_text(fine["robot"]["urdf"])[0]
    rows = sweep.run_batch([stiff, fine], urdf)
    assert [r["status"] for r in rows] == ["diverged", "ok"]
    assert rows[0]["message"].startswith("diverged at")
    friction = {**fine["plant"]["friction"], "smoothing": -1.0}
    broken = {**fine, "plant": {**fine["plant"], "friction": friction}}
    failed = sweep.run_case(broken, urdf)  # a scenario that skipped resolve() fails in its own row
    assert failed["status"] == "failed" and "plant.friction.smoothing" in failed["message"]


# ----------------------------------------------------------------------------------- output paths
def test_a_full_disk_during_the_write_is_one_line_and_exit_2(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    import pandas as pd

    def full(self: Any, path: Any, **kwargs: Any) -> None:
        Path(path).write_bytes(b"PAR1")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(pd.DataFrame, "to_parquet", full)
    out = tmp_path / "new" / "run"
    code = cli.main(["simulate", *_sets(SHORT), "--out", str(out)])
    err = capfd.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "--out" in lines[0] and "No space left on device" in lines[0], err
    assert not (tmp_path / "new").exists()  # the folders it made are gone, and no temporary file


# A shell inside a mount namespace of its own: mount a 12 KiB tmpfs on $1, run the rest, and say (exit
# 98) if a metrics.json was left on it. The tmpfs exists only in that namespace and goes with it.
_TINY_FS = """dir=$1; shift
mount -t tmpfs -o size=12k tmpfs "$dir" || exit 97
stat -f -c 'tmpfs: %b blocks of %S bytes' "$dir" >&2
"$@"; code=$?
if [ -e "$dir/run/metrics.json" ]; then exit 98; fi
exit $code"""


def test_a_real_full_file_system(tmp_path: Path) -> None:
    """On a 12 KiB tmpfs the probe or the write fails: exit 2, one line, no result. The tmpfs is
    mounted in a mount namespace of the test's own (``unshare --mount``; a user that is not root
    gets one with a user namespace, ``--user --map-root-user``), so nothing outlives the test."""
    mount = tmp_path / "tiny"
    mount.mkdir()
    unshare = shutil.which("unshare")
    if unshare is None:
        unavailable("unshare (util-linux) is not installed")
    as_root = [] if os.geteuid() == 0 else ["--user", "--map-root-user"]
    shell = [unshare, *as_root, "--mount", "sh", "-c", _TINY_FS, "sh", str(mount)]
    probe = subprocess.run([*shell, "true"], capture_output=True, text=True, check=False)
    if probe.returncode != 0:
        unavailable(f"cannot mount a tmpfs in a namespace of its own here ({probe.stderr.strip()})")
    blocks, size = (int(word) for word in probe.stderr.split()[1:5:3])
    assert blocks * size <= 16384, probe.stderr  # the run below writes into the 12 KiB tmpfs
    simulate_ = [sys.executable, "-m", "ddrobot.cli", "simulate", *_sets(SHORT), "--out", str(mount / "run")]
    proc = subprocess.run([*shell, *simulate_], capture_output=True, text=True, timeout=300, check=False)
    err = proc.stderr.replace(probe.stderr, "", 1)
    assert proc.returncode == 2, (proc.returncode, proc.stderr)  # 98: a metrics.json was left
    assert len(err.strip().splitlines()) == 1 and "No space left on device" in err and "--out" in err, err
    assert not any(mount.iterdir())  # outside the namespace the folder is as it was


# The command as an unprivileged user would run it, with the run itself replaced by an exit: whether
# the refusal came before the run shows in the exit code, with no timing.
_RUN_STARTED = 3
_NO_RUN = f"""import sys
import ddrobot.simulation
def started(*args, **kwargs):
    print("the run started", file=sys.stderr)
    sys.exit({_RUN_STARTED})
ddrobot.simulation.compile_kernels = ddrobot.simulation.simulate = started
from ddrobot import cli
sys.exit(cli.main(sys.argv[1:]))"""


def _as_an_unprivileged_user() -> list[str]:
    """The command prefix that drops root's privileges: user nobody, keeping only the capability to
    read and search every folder (the interpreter may live in /root), not to write into them."""
    if os.geteuid() != 0:
        return []
    import pwd

    setpriv = shutil.which("setpriv")
    if setpriv is None:
        unavailable("running as root, the test needs setpriv (util-linux) to run as user nobody")
    nobody = pwd.getpwnam("nobody")
    caps = "-all,+dac_read_search"
    prefix = [setpriv, f"--reuid={nobody.pw_uid}", f"--regid={nobody.pw_gid}", "--clear-groups",
              f"--inh-caps={caps}", f"--ambient-caps={caps}", f"--bounding-set={caps}"]  # fmt: skip
    probe = subprocess.run([*prefix, sys.executable, "-c", "import os; print(os.geteuid())"],
                           capture_output=True, text=True, check=False)  # fmt: skip
    if probe.returncode != 0 or probe.stdout.strip() != str(nobody.pw_uid):
        unavailable(f"setpriv cannot run python as user nobody here ({probe.stderr.strip()})")
    return prefix


def test_an_unwritable_out_is_refused_before_the_run(tmp_path: Path) -> None:
    """A folder its user cannot write into: exit 2, one line naming --out, before the run starts.
    Root may write anywhere, so as root (CI) the command runs as user nobody."""
    prefix = _as_an_unprivileged_user()
    locked, open_ = tmp_path / "locked", tmp_path / "open"
    locked.mkdir(mode=0o555)
    for folder in (open_, tmp_path / "numba"):
        folder.mkdir()
        folder.chmod(0o777)
    # numba's cache next to ddrobot's sources is not the user's to write: one of its own (nothing is
    # compiled, the run never starts)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}

    def simulate_into(folder: Path) -> subprocess.CompletedProcess[str]:
        command = [*prefix, sys.executable, "-c", _NO_RUN, "simulate", *_sets(SHORT), "--out", str(folder)]
        return subprocess.run(command, capture_output=True, text=True, timeout=300, check=False, env=env)

    try:
        refused = simulate_into(locked / "run")
        assert refused.returncode == 2, (refused.returncode, refused.stderr)
        lines = refused.stderr.strip().splitlines()
        assert len(lines) == 1 and "--out" in lines[0] and "Permission denied" in lines[0], refused.stderr
        assert not (locked / "run").exists()
        # the same user and command with a folder it may write into: the run starts, so what was refused
        # above is the folder
        allowed = simulate_into(open_ / "run")
        assert allowed.returncode == _RUN_STARTED, (allowed.returncode, allowed.stderr)
    finally:
        locked.chmod(0o700)


# ---------------------------------------------------------------------------------------- signals
def _handler_installed(pid: int, sig: int = signal.SIGTERM, timeout: float = 60) -> None:
    """Wait until process ``pid`` catches ``sig`` (ddrobot's handlers are in place)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        status = Path(f"/proc/{pid}/status").read_text()
        caught = int(next(line for line in status.splitlines() if line.startswith("SigCgt:")).split()[1], 16)
        if caught & (1 << (sig - 1)):
            return
        time.sleep(0.02)
    raise AssertionError("ddrobot never installed its signal handlers")


def _live_in_group(pgid: int) -> list[int]:
    """Processes of group ``pgid`` that are running (zombies waiting for a reaper aside)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            out.append(int(stat.parent.name))
    return out


def _kill_group(proc: subprocess.Popen[str]) -> None:
    """Clean up a test's own process group (started with start_new_session=True)."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(timeout=30)


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc")
@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_stops_simulate_without_a_result(tmp_path: Path, sig: int, code: int) -> None:
    out = tmp_path / "run"
    slow = {"sim.integrator": "ode:dop853", "trajectory.duration_s": 20.0}  # ~1 min on the python loop
    proc = _popen("simulate", *_sets(slow), "--out", str(out), start_new_session=True)
    try:
        _handler_installed(proc.pid)
        time.sleep(1.0)  # into the run
        t0 = time.monotonic()
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
        assert time.monotonic() - t0 < 30
    finally:
        _kill_group(proc)
    assert proc.returncode == code, err
    assert "Traceback" not in err and signal.Signals(sig).name in err
    assert not (out / "metrics.json").exists()
    assert not out.exists() or not any(p.suffix == ".tmp" for p in out.iterdir())


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc")
def test_sigterm_stops_reproduce_and_its_pool(tmp_path: Path) -> None:
    """SIGTERM to ``reproduce`` alone (not its group): its pool's workers are stopped too, no report."""
    out = tmp_path / "paper"
    out.mkdir()
    (out / "metrics.json").write_text("{}")  # an earlier run's: must not survive an interrupted rerun
    proc = _popen("reproduce", "--quick", "--workers", "2", "--out", str(out), start_new_session=True)
    try:
        _handler_installed(proc.pid)
        time.sleep(4.0)  # kernels loaded, pool started
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        assert time.monotonic() - t0 < 30
        deadline = time.monotonic() + 10  # the pool's workers stop with it
        while _live_in_group(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _live_in_group(proc.pid) == []
    finally:
        _kill_group(proc)
    assert proc.returncode == 143, err
    assert not (out / "metrics.json").exists() and not (out / "report.html").exists()


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc")
def test_sigterm_stops_a_sweep_and_a_rerun_resumes(tmp_path: Path) -> None:
    """SIGTERM to ``ddrobot sweep`` (embedded cluster): exit 143, the finished rows kept, no summary;
    the rerun runs only the rest."""
    spec = tmp_path / "spec.toml"
    spec.write_text(  # six cases of ~1 s each on the python loop, two per batch
        '[set]\n"trajectory.duration_s" = 0.3\n"trajectory.settle_s" = 0.0\n'
        '"sim.integrator" = "ode:dop853"\n[grid]\n"sensor.seed" = [1, 2, 3, 4, 5, 6]\n'
    )
    out = tmp_path / "sweep"
    proc = _popen("sweep", str(spec), "--out", str(out), "--workers", "1", start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not list((out / "results").glob("*.parquet")) and time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=90)
    finally:
        _kill_group(proc)
    assert proc.returncode == 143, err
    finished = len(list((out / "results").glob("*.parquet")))
    assert 1 <= finished < 6, finished
    assert not (out / "summary.html").exists()
    assert not list((out / "results").glob(".*.tmp"))
    run = sweep.execute(spec, out, workers=1, progress=False)
    assert (run.ran, run.skipped) == (6 - finished, finished)
    assert len(run.table) == 6 and run.table["case_id"].is_unique and (run.table["status"] == "ok").all()
    assert (out / "summary.html").is_file()
