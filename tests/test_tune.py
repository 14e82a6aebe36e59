"""ddrobot tune: the tuner against closed-form optima, constraints, resuming, spec errors.

The reference problem: a rigid arm under computed torque with the exact model, no friction, ripple
or noise, an ideal encoder and no disturbance observer, so each motor's error after a reference
step of e0 obeys ë + 2ζωn ė + ωn² e = 0. Its integral of squared error is
ISE = e0² (1 + 4ζ²) / (4ζωn), least at ζ = 1/2; the run's RMS error is √(ISE / T) for a run of T
seconds, so the tuned RMS is at best e0 / √(ωn T). The loop PD/s² has the phase margin
atan(2ζ√x), x = 2ζ² + √(4ζ⁴ + 1) (continuous time; sampling only lowers it).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import brentq

from ddrobot import scenario as sc
from ddrobot import tune
from ddrobot.cli import main
from ddrobot.errors import InputError
from ddrobot.simulation import build_robot
from ddrobot.tune_spec import load_spec

BANDWIDTH_HZ, HOLD_S, R0, R1 = 5.0, 1.0, 0.44, 0.46
RIGID = {
    "trajectory.kind": "step", "trajectory.r_start": R0, "trajectory.r_end": R1,
    "trajectory.settle_s": HOLD_S,
    "plant.flex.enabled": False, "plant.friction.coulomb": 0.0, "plant.friction.viscous": 0.0,
    "plant.ripple.amplitude": 0.0, "plant.torque_limit": 1000.0, "controller.model.mass_scale": 1.0,
    "controller.model.payload_mass": 0.058, "controller.model.payload_inertia": 0.29e-3,  # = the plant's
    "sensor.counts_per_rev": 0, "sensor.noise_counts": 0.0, "controller.dob.bandwidth_hz": 0.0,
    "controller.pd.bandwidth_hz": BANDWIDTH_HZ,
}  # fmt: skip
DAMPING = "controller.pd.damping"


def rigid_spec(trials: int, seed: int = 0, **constraints: float) -> dict:
    return {
        "tune": {"variants": ["raw"], "trials": trials, "seed": seed},
        "set": RIGID,
        "parameters": {DAMPING: {"low": 0.2, "high": 2.0, "log": True}},
        "objective": {"metric": "tracking_error_rms", "aggregate": "worst"},
        "constraints": constraints,
    }


def phase_margin_deg(zeta: float) -> float:
    x = 2 * zeta**2 + math.sqrt(4 * zeta**4 + 1)
    return math.degrees(math.atan(2 * zeta * math.sqrt(x)))


def study_trials(folder: Path, variant: str = "raw") -> list:
    return tune.open_studies(folder)[variant].get_trials(deepcopy=False)


class Counter:
    """evaluate_trial that counts its calls, and raises KeyboardInterrupt on call ``stop``."""

    def __init__(self, stop: int | None = None) -> None:
        self.calls, self.stop, self.inner = 0, stop, tune.evaluate_trial

    def __call__(self, *args, **kwargs):
        self.calls += 1
        if self.calls == self.stop:
            raise KeyboardInterrupt
        return self.inner(*args, **kwargs)


def test_tuner_finds_the_closed_form_damping_of_a_rigid_pd_loop(tmp_path: Path) -> None:
    run = tune.execute(rigid_spec(30), tmp_path, in_process=True, progress=False)
    best = run.summary["variants"]["raw"]
    model = build_robot(sc.resolve(sc.load(), RIGID), controller=False)
    e0 = np.abs(model.inverse_kinematics(R1, 0.0) - model.inverse_kinematics(R0, 0.0)).max()
    optimum = e0 / math.sqrt(2 * math.pi * BANDWIDTH_HZ * HOLD_S)  # rad RMS at ζ = 1/2
    assert best["params"][DAMPING] == pytest.approx(0.5, abs=0.05)  # stated tolerance: ζ within ±0.05
    assert best["objective"] == pytest.approx(optimum, rel=0.01)  # and its RMS within 1 % of the optimum
    assert best["feasible"] == best["trials"] == 30
    assert run.evaluated == 30
    for name in (
        "history.parquet",
        "tuning.json",
        "best/raw.toml",
        "pareto.png",
        "history.png",
        "summary.html",
    ):
        assert (tmp_path / name).is_file(), name
    scenario = sc.load(tmp_path / "best" / "raw.toml")  # a scenario file `ddrobot simulate` accepts
    assert scenario["controller"]["pd"]["damping"] == best["params"][DAMPING]
    assert scenario["controller"]["feedback"] == "raw"


def test_a_trial_that_violates_the_phase_margin_is_never_the_best(tmp_path: Path) -> None:
    bound = 65.0  # ζ = 1/2 has 51.8° (continuous); ≥ 65° needs ζ ≥ 0.697
    zeta_bound = brentq(lambda z: phase_margin_deg(z) - bound, 0.3, 2.0)
    run = tune.execute(rigid_spec(20, phase_margin_deg=bound), tmp_path, in_process=True, progress=False)
    best = run.summary["variants"]["raw"]
    assert best["phase_margin_min_deg"] >= bound
    assert best["params"][DAMPING] > zeta_bound
    history = pd.read_parquet(tmp_path / "history.parquet")
    bad = history[~history["feasible"]]
    assert len(bad) and (bad["failed"] == "phase_margin_deg").all()
    assert (bad["failed_value"] < bound).all() and (bad["failed_case"] == 0).all()
    assert (bad["violation.phase_margin_deg"] > 0).all() and bad["objective"].isna().all()  # not simulated
    assert (history.loc[history["feasible"], "phase_margin_min_deg"] >= bound).all()
    assert run.summary["variants"]["raw"]["failed_constraints"] == {"phase_margin_deg": len(bad)}


def test_a_rerun_continues_the_study_without_repeating_finished_trials(tmp_path, monkeypatch) -> None:
    first = tune.execute(rigid_spec(4), tmp_path, in_process=True, progress=False)
    assert first.evaluated == 4
    before = [(t.number, t.params, t.value) for t in study_trials(tmp_path)]
    counter = Counter()
    monkeypatch.setattr(tune, "evaluate_trial", counter)
    tune.execute(rigid_spec(8), tmp_path, in_process=True, progress=False)
    assert counter.calls == 4  # exactly the missing trials
    after = study_trials(tmp_path)
    assert [(t.number, t.params, t.value) for t in after[:4]] == before
    assert [t.state.name for t in after] == ["COMPLETE"] * 8
    tune.execute(rigid_spec(8), tmp_path, in_process=True, progress=False)
    assert counter.calls == 4  # nothing left to do


def test_an_interrupted_tune_resumes_and_evaluates_the_cut_trial_again(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(tune, "evaluate_trial", Counter(stop=3))
    with pytest.raises(KeyboardInterrupt):
        tune.execute(rigid_spec(5), tmp_path, in_process=True, progress=False)
    partial = tune.read_tuning(tmp_path)
    assert not partial["complete"] and partial["variants"]["raw"]["trials"] == 2
    assert not (tmp_path / "summary.html").exists()  # an interrupted run does not look complete
    done = [(t.number, t.params, t.value) for t in study_trials(tmp_path)[:2]]
    cut = study_trials(tmp_path)[2]
    assert cut.state.name == "RUNNING"
    counter = Counter()
    monkeypatch.setattr(tune, "evaluate_trial", counter)
    run = tune.execute(rigid_spec(5), tmp_path, in_process=True, progress=False)
    assert counter.calls == 3 and run.evaluated == 3
    trials = study_trials(tmp_path)
    assert [(t.number, t.params, t.value) for t in trials[:2]] == done
    assert trials[2].state.name == "FAIL"
    retry = [t for t in trials if t.user_attrs.get("retry_of") == 2]
    assert len(retry) == 1 and retry[0].params == cut.params and retry[0].state.name == "COMPLETE"
    assert run.summary["complete"] and run.summary["variants"]["raw"]["trials"] == 5


def _trials_of(folder: Path) -> list:
    return [(t.number, t.params, t.value, t.user_attrs["result"]["failed"]) for t in study_trials(folder)]


def test_the_same_spec_asks_the_same_trials_on_any_cluster(tmp_path: Path) -> None:
    """Rounds of asked trials, told in trial order: in this process, on the embedded cluster with
    1 or 2 workers and on a separate scheduler, the same trials (parameters, values, failures) and
    the same best. Some trials fail the phase margin, so the case order between rounds acts."""
    from distributed import LocalCluster

    spec = rigid_spec(6, seed=4, phase_margin_deg=60.0)
    spec["tune"]["batch"] = 3
    spec["parameters"]["controller.pd.bandwidth_hz"] = {"low": 2.0, "high": 12.0}
    spec["set"] = {k: v for k, v in RIGID.items() if k != "controller.pd.bandwidth_hz"}
    spec["cases"] = {"grid": {"plant.mass_scale": [0.9, 1.1]}}
    inline = tune.execute(spec, tmp_path / "inline", in_process=True, progress=False)
    expected = _trials_of(tmp_path / "inline")
    failures = [f for *_, f in expected]
    assert "phase_margin_deg" in failures and None in failures  # feasible and infeasible trials
    for workers in (1, 2):
        run = tune.execute(spec, tmp_path / f"workers{workers}", workers=workers, progress=False)
        assert _trials_of(tmp_path / f"workers{workers}") == expected
        assert run.summary["variants"] == inline.summary["variants"]
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        tune.execute(spec, tmp_path / "scheduler", scheduler=cluster.scheduler_address, progress=False)
    assert _trials_of(tmp_path / "scheduler") == expected


def test_a_rerun_may_change_the_batch_but_not_the_spec(tmp_path: Path) -> None:
    """tune.batch, like tune.trials, only changes how the rest of the study runs: a rerun with
    another batch continues the study (spec.toml records the new batch)."""
    spec = rigid_spec(2)
    spec["tune"]["batch"] = 1
    tune.execute(spec, tmp_path, in_process=True, progress=False)
    spec["tune"].update(batch=3, trials=4)
    run = tune.execute(spec, tmp_path, in_process=True, progress=False)
    assert run.evaluated == 2 and len(study_trials(tmp_path)) == 4
    assert load_spec(tmp_path / "spec.toml").batch == 3


def test_another_spec_on_a_tuned_folder_needs_force(tmp_path: Path) -> None:
    tune.execute(rigid_spec(2), tmp_path, in_process=True, progress=False)
    other = rigid_spec(2)
    other["parameters"][DAMPING]["high"] = 1.5
    with pytest.raises(InputError, match="parameters differs"):
        tune.execute(other, tmp_path, in_process=True, progress=False)
    run = tune.execute(other, tmp_path, in_process=True, progress=False, force=True)
    assert run.evaluated == 2 and len(study_trials(tmp_path)) == 2


def mutate(path: str, value: object) -> dict:
    spec = rigid_spec(2)
    *parents, last = path.split("/")
    node = spec
    for part in parents:
        node = node.setdefault(part, {})
    node[last] = value
    return spec


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        ("colour", 1, "colour: unknown key"),
        ("tune/sampler", "grid", "tune.sampler: 'grid' is not allowed; one of tpe, cmaes"),
        ("tune/trials", 0, "tune.trials: 0 is not allowed; a whole number from 1 to 100,000"),
        ("tune/batch", 300, "tune.batch: 300 is not allowed; a whole number from 1 to 256"),
        ("tune/seed", -1, "tune.seed: -1 is not allowed; a whole number from 0 to 4,294,967,295"),
        ("cases/sample", {"n": 20000, "ranges": {"plant.payload.mass": [0.0, 1.0]}},
         "cases.sample.n: 20000 is not allowed; a whole number from 1 to 10,000"),
        ("constraints/phase_margin_deg", 120.0,
         "constraints.phase_margin_deg: 120.0 is not allowed; a number from 0 to 90 degrees"),
        ("constraints/gain_margin_db", -3.0, "constraints.gain_margin_db: -3.0 is not allowed; a number"),
        ("constraints/sensitivity_peak_db", 50.0, "constraints.sensitivity_peak_db: 50.0 is not allowed"),
        ("tune/variants", ["fast"], "tune.variants: ['fast'] is not allowed"),
        ("parameters/plant.nothing", {"low": 1, "high": 2}, "parameters.plant.nothing: unknown key"),
        (f"parameters/{DAMPING}/high", 0.1, f"parameters.{DAMPING}.high: 0.1 is not allowed"),
        (f"parameters/{DAMPING}/step", 0.1, f"parameters.{DAMPING}.step: unknown key"),
        ("parameters/controller.observer.bandwidth_hz", {"low": 1.0, "high": 1500.0},
         "controller.observer.bandwidth_hz: 1500.0 is not allowed; > 0 and < 1000 Hz"),
        ("parameters/controller.pd.bandwidth_hz", {"low": 1.0, "high": 9.0},
         "parameters.controller.pd.bandwidth_hz: not allowed; the key is also in [set]"),
        ("parameters/sim.engine", {"low": 1, "high": 2}, "parameters.sim.engine: 'auto' is not a number"),
        ("cases/grid/plant.flex.frequency_hz", [], "cases.grid.plant.flex.frequency_hz: [] is not allowed"),
        ("cases/grid/controller.pd.damping", [0.5], "cases.grid.controller.pd.damping: not allowed"),
        ("cases/grid/plant.payload.mass", [-1.0], "plant.payload.mass: -1.0 is not allowed"),
        ("cases/sample", {"n": 4, "ranges": {"plant.payload.mass": [1.0, 0.0]}},
         "cases.sample.ranges.plant.payload.mass: [1.0, 0.0] is not allowed; low ≤ high"),
        ("objective/aggregate", "median", "objective.aggregate: 'median' is not allowed"),
        ("constraints/phase_margin_deg", "thirty", "constraints.phase_margin_deg: 'thirty' is not allowed"),
        ("constraints/overshoot", 1.0, "constraints.overshoot: unknown key"),
    ],
)  # fmt: skip
def test_a_bad_spec_field_is_one_error_naming_it(path: str, value: object, message: str) -> None:
    with pytest.raises(InputError) as info:
        load_spec(mutate(path, value))
    text = str(info.value)
    assert text.startswith("tune spec ") and message in text and "\n" not in text


def test_a_latin_hypercube_sample_of_cases_covers_its_ranges() -> None:
    spec = load_spec(
        mutate("cases/sample", {"n": 5, "seed": 2, "ranges": {"plant.payload.mass": [0.0, 1.0]}})
    )
    masses = sorted(c.scenario["plant"]["payload"]["mass"] for c in spec.cases)
    assert len(masses) == 5
    assert all(i / 5 <= m < (i + 1) / 5 for i, m in enumerate(masses))  # one point per stratum


def test_cli_bad_spec_exits_2_with_one_line(tmp_path: Path, capsys) -> None:
    spec = tmp_path / "spec.toml"
    spec.write_text('[tune]\nsampler = "grid"\n')
    assert main(["tune", str(spec), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "ddrobot: error: tune spec tune.sampler: 'grid' is not allowed; one of tpe, cmaes"
    assert main(["tune", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "out")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert main(["tune", str(spec), "--out", str(tmp_path / "out"), "--trials", "0"]) == 2
    assert "--trials" in capsys.readouterr().err


SHIPPED = {  # spec → (reading of the mode, compliance feedforward tuned)
    "robust_tuning": ("drive", False),
    "robust_tuning_engineer": ("drive", True),
    "robust_tuning_distal": ("distal", False),
    "robust_tuning_distal_engineer": ("distal", True),
}


@pytest.mark.parametrize("name", SHIPPED)
def test_the_shipped_spec_parses_and_the_shipped_result_reads(name: str) -> None:
    spec = load_spec(sc.EXPERIMENTS / f"{name}.toml")
    assert spec.variants == ("conventional", "model-correction", "notch")
    masses = {c.scenario["plant"]["payload"]["mass"] for c in spec.cases}
    modes = {c.scenario["plant"]["flex"]["frequency_hz"] for c in spec.cases}
    scales = {c.scenario["controller"]["model"]["mass_scale"] for c in spec.cases}
    readings = {c.scenario["plant"]["flex"]["reading"] for c in spec.cases}
    assert (min(masses), max(masses), min(modes), max(modes)) == (0.0, 1.0, 15.0, 35.0)
    assert (min(scales), max(scales)) == (0.85, 1.15)
    reading, feedforward = SHIPPED[name]
    assert readings == {reading}
    assert ("controller.feedforward.compliance_s2" in {p.key for p in spec.parameters}) is feedforward
    folder = sc.EXPERIMENTS / f"{name}_result"
    result = tune.read_tuning(folder)
    assert result["complete"] and set(result["variants"]) == set(spec.variants)
    scenario = tune.tuned_scenario("model-correction", folder)
    params = result["variants"]["model-correction"]["params"]
    for key, value in params.items():  # a per-motor key holds the tuned value for every motor
        assert np.allclose(sc.get(scenario, key), value, rtol=1e-12), key


def test_cma_es_finds_the_same_optimum_in_two_dimensions(tmp_path: Path) -> None:
    """CMA-ES (the ``cmaes`` package; Optuna's sampler needs ≥ 2 parameters): the PD bandwidth's
    range tops out at 5 Hz, where the ISE e0² (1 + 4ζ²) / (4ζω) is least, at ζ = 1/2."""
    spec = rigid_spec(40)
    spec["tune"]["sampler"] = "cmaes"
    spec["parameters"]["controller.pd.bandwidth_hz"] = {"low": 3.0, "high": BANDWIDTH_HZ}
    spec["set"] = {k: v for k, v in RIGID.items() if k != "controller.pd.bandwidth_hz"}
    run = tune.execute(spec, tmp_path, in_process=True, progress=False)
    best = run.summary["variants"]["raw"]["params"]
    assert best[DAMPING] == pytest.approx(0.5, abs=0.1)
    assert best["controller.pd.bandwidth_hz"] > 0.9 * BANDWIDTH_HZ
