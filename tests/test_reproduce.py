"""The paper's experiment end to end (quick mode: the five variants, no robustness grid)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from ddrobot.report import render, write_report
from ddrobot.reproduce import VARIANTS, evaluate_claims, reproduce
from ddrobot.results import is_result


@pytest.fixture(scope="module")
def paper(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("paper")
    reproduce(out, progress=False, quick=True)
    return out


def _metrics(folder: Path) -> dict:
    return json.loads((folder / "metrics.json").read_text())


def test_order_of_magnitude_tracking_improvement(paper: Path) -> None:
    claims = _metrics(paper)["claims"]
    ti = claims["tracking_improvement"]
    assert ti["holds"] and all(r >= 10 for r in ti["rms"]), ti
    assert ti["peak_holds"] and all(r >= 5 for r in ti["peak"]), ti
    # the shared-gain conventional loop survives the run but its linearized loop is unstable
    stable = claims["conventional_stable"]
    assert stable["simulated_stable"] and stable["linear_stable"] is False and not stable["holds"]
    assert 1.0 < stable["spectral_radius"] < 1.001
    assert claims["raw_vibrates"]["holds"]


def test_claims_at_rotor_link_and_wafer(paper: Path) -> None:
    metrics = _metrics(paper)
    claims = metrics["claims"]
    link, wafer = claims["tracking_improvement_link"], claims["tracking_improvement_wafer"]
    assert all(5 < r < 10 for r in link["rms"]) and not link["holds"], link
    assert 5 < wafer["rms"] < 10 and 4 < wafer["peak"] < 5 and not wafer["holds"], wafer
    first = metrics["headline"][0]
    assert "holds at the rotor but not at the link side or at the wafer" in first, first
    assert "unstable" in metrics["headline"][1]
    head = (paper / "report.html").read_text().split('<div class="headline">')[1].split("</div>")[0]
    assert "at the link side RMS 9.2×, 5.8×" in head and "unstable" in head


def test_velocity_delay_and_estimator_response(paper: Path) -> None:
    metrics = _metrics(paper)
    delay = metrics["variants"]["model-correction"]["velocity_delay_ms"]
    # 2nd-order low-pass at 20 Hz, ζ 0.7: group delay 2ζ/ωc = 11.1 ms (plus half a sample of the derivative)
    assert all(-12.0 < d < -11.0 for d in delay["filtered"]), delay
    assert all(0.2 < d < 2.0 for d in delay["observed"]), delay  # the model error makes it lead
    assert all(-0.5 < d < 0.0 for d in delay["synthetic"]), delay
    syn = metrics["estimators"]["estimates"]["synthetic"]
    assert all(2.0 < m["peak_gain_db"] < 3.5 and 8.0 < m["peak_lead_deg"] < 15.0 for m in syn), syn
    obs = metrics["estimators"]["estimates"]["observed"]
    assert all(m["relative_error"]["cutoff"] > 10 * m["relative_error"]["1"] for m in obs)  # high-pass


def test_vibration_load_and_slip(paper: Path) -> None:
    metrics = _metrics(paper)
    claims = metrics["claims"]
    assert claims["vibration_suppression"]["holds"]
    load = metrics["load_disturbance"]["experiments"]
    assert set(load) == {"step", "sine-5hz", "sine-20hz"}
    step = load["step"]["variants"]
    assert step["model-correction"]["recovery_time_s"] < step["conventional"]["recovery_time_s"]
    assert load["sine-5hz"]["variants"]["model-correction"]["recovery_time_s"] is None  # sustained
    assert set(claims["load_disturbance"]["peak_deviation_ratio"]) == set(load)
    for name, m in metrics["variants"].items():
        assert m["slip_margin_mps2"] == pytest.approx(
            m["wafer_acceleration_limit"] - m["peak_wafer_acceleration"]
        )
        if name != "raw":
            assert -0.02 < m["slip_margin_ratio"] < 0.0, (name, m["slip_margin_ratio"])  # all slip, barely
    assert not claims["no_slip"]["holds"]


def test_report_text_follows_the_data(paper: Path, tmp_path: Path) -> None:
    copy = tmp_path / "paper"
    shutil.copytree(paper, copy)
    text = render(copy)
    assert "330 Hz and 454 Hz" in text and "300–450" not in text
    metrics = _metrics(copy)
    metrics["variants"]["model-correction"]["natural_frequencies_hz"]["free"] = [111.0, 222.0]
    (copy / "metrics.json").write_text(json.dumps(metrics))
    assert "111 Hz and 222 Hz" in render(copy)


def test_synthetic_velocity_beats_filtered_and_observed(paper: Path) -> None:
    claims = _metrics(paper)["claims"]
    # Against the rigid-body velocity the paper's claim holds on both motors.
    rigid = claims["synthetic_vs_best_other_rigid"]
    assert rigid["holds"] and all(v < 0.75 for v in rigid["value"]), rigid
    # Against the raw rotor velocity, its 300-450 Hz vibration is a floor under every estimator:
    # synthetic is still the best estimate, but on motor 1 by less than the 0.75 the issue asks.
    raw_ref = claims["synthetic_vs_best_other"]["value"]
    assert all(v < 1.0 for v in raw_ref), raw_ref
    assert raw_ref[1] < 0.75


def test_outputs_exist(paper: Path) -> None:
    for name in ("fig4_velocity_motor1.png", "fig5_velocity_motor2.png", "fig6_tracking_motor1.png",
                 "fig7_tracking_motor2.png", "fig6_7_tracking_wafer.png", "wafer_error.png",
                 "load_disturbance.png", "estimators.png", "report.html", "playback.html", "loop.png",
                 "sensitivity.png", "compliance.png", "steps.png", "poles.png"):  # fmt: skip
        assert (paper / name).stat().st_size > 1000, name
    for variant in VARIANTS:
        assert is_result(paper / variant)
    assert set(_metrics(paper)["variants"]) == set(VARIANTS)
    assert 'href="playback.html"' in (paper / "report.html").read_text()
    servo = _metrics(paper)["servo_analysis"]
    assert servo["margins"]["model-correction"]["phase_deg"][0] > 30
    assert "Margins, sensitivity, compliance and step responses" in (paper / "report.html").read_text()


def _tuning(folder: Path, objectives: dict[str, float | None]) -> Path:
    """A hand-written tuning.json: each variant's objective, the rest fixed."""
    folder.mkdir(parents=True)
    variants = {
        name: {"objective": value, "phase_margin_min_deg": 35.0, "gain_margin_min_db": 8.0,
               "sensitivity_peak_max_db": 5.0, "feasible": 10 if value else 0, "trials": 20,
               "params": {"controller.pd.bandwidth_hz": 7.0} if value else None,
               "scenario": f"best/{name}.toml" if value else None}
        for name, value in objectives.items()
    }  # fmt: skip
    data = {"schema": "ddrobot.tune/1", "complete": True, "description": "test",
            "objective": {"metric": "wafer_error_rms_m", "aggregate": "worst"},
            "constraints": {"stable": True, "phase_margin_deg": 30.0, "no_saturation": True},
            "trials_per_variant": 20, "variants": variants,
            "cases": [{"plant.payload.mass": m, "plant.flex.frequency_hz": f}
                      for m in (0.0, 1.0) for f in (15, 35)]}  # fmt: skip
    (folder / "tuning.json").write_text(json.dumps(data))
    return folder


def test_robust_tuning_row_reads_a_tuning_result(tmp_path: Path) -> None:
    from ddrobot.claims import headline
    from ddrobot.reproduce import robust_tuning_summary

    objectives = {"raw": None, "conventional": 3e-4, "notch": 2e-4, "model-correction": 1e-4}
    folder = _tuning(tmp_path / "t", objectives)
    robust = robust_tuning_summary(folder)
    assert robust["best_other"] == "notch" and robust["ratio"] == pytest.approx(2.0)
    assert robust["cases"] == 4 and "plant.payload.mass 0–1" in robust["case_spans"]
    assert robust["constraint_text"] == "phase margin ≥ 30°, no saturation"
    line = headline({}, None, robust)[-1]
    assert "0.1 mm with model correction against 0.2 mm" in line and "notch / model correction = 2×" in line
    assert robust_tuning_summary(tmp_path / "missing") is None


def test_report_claims_are_computed_from_metrics_json(paper: Path, tmp_path: Path) -> None:
    copy = tmp_path / "paper"
    shutil.copytree(paper, copy)
    items = render(copy).split("<h2>Claims</h2>")[1].split("<h2>")[0].split("</li>")
    assert "at the rotor" in items[0] and "fails" not in items[0]
    assert "at the link side" in items[1] and "fails" in items[1]
    metrics = _metrics(copy)
    metrics["variants"]["conventional"]["tracking_error_rms"] = [
        2 * v for v in metrics["variants"]["model-correction"]["tracking_error_rms"]
    ]
    (copy / "metrics.json").write_text(json.dumps(metrics))
    write_report(copy)
    claims_html = (copy / "report.html").read_text().split("<h2>Claims</h2>")[1].split("<h2>")[0]
    first = claims_html.split("</li>")[0]
    assert "2, 2" in first and "fails" in first


def test_evaluate_claims_thresholds() -> None:
    def run(rms: list[float], peak: list[float], filtered: float, observed: float, synthetic: float) -> dict:
        vel = {"filtered": [filtered] * 2, "observed": [observed] * 2, "synthetic": [synthetic] * 2}
        return {"tracking_error_rms": rms, "tracking_error_peak": peak, "diverged": False,
                "velocity_error_rms": vel, "velocity_error_rms_rigid": vel}  # fmt: skip

    mc = run([1.0, 1.0], [1.0, 1.0], 0.04, 0.01, 0.007)
    ok = evaluate_claims(run([10.0, 12.0], [5.0, 6.0], 0, 0, 0), mc)
    assert ok["tracking_improvement"]["holds"] and ok["tracking_improvement"]["peak_holds"]
    assert ok["synthetic_vs_best_other"]["holds"]  # 0.7 < 0.75
    bad = evaluate_claims(
        run([9.9, 12.0], [4.9, 6.0], 0, 0, 0), run([1.0, 1.0], [1.0, 1.0], 0.04, 0.01, 0.0075)
    )
    assert not bad["tracking_improvement"]["holds"] and not bad["tracking_improvement"]["peak_holds"]
    assert not bad["synthetic_vs_best_other"]["holds"]  # 0.75 is not < 0.75


def test_fair_comparison_picks_the_best_admissible_grid_point() -> None:
    from ddrobot.reproduce import FAIR_GRID, fair_comparison

    def m(rms: list[float], diverged: bool = False, saturated: bool = False) -> dict:
        return {"tracking_error_rms": rms, "diverged": diverged, "saturated": saturated}

    pd_hz, dob, cut = (FAIR_GRID[k] for k in FAIR_GRID)
    name = lambda v, a, b, c: f"{v}|{a:g},{b:g},{c:g}"  # noqa: E731
    results = {
        name("conventional", pd_hz[1], dob[0], cut[1]): m([2e-4, 3e-4]),  # worst 3e-4
        name("conventional", pd_hz[2], dob[0], cut[1]): m([1e-4, 2.5e-4]),  # worst 2.5e-4: best
        name("conventional", pd_hz[3], dob[0], cut[1]): m([1e-5, 1e-5], saturated=True),  # excluded
        name("conventional", pd_hz[0], dob[1], cut[0]): m([1e-6, 1e-6], diverged=True),  # excluded
        name("notch", pd_hz[0], dob[1], cut[-1]): m([4e-4, 1e-4]),
    }
    fair = fair_comparison(results, m([1e-4, 1.25e-4]))
    conv = fair["conventional"]
    assert conv["best"] == {k: v for k, v in zip(FAIR_GRID, (pd_hz[2], dob[0], cut[1]), strict=True)}
    assert conv["ratio"] == pytest.approx(2.5e-4 / 1.25e-4) and conv["admissible"] == 2
    assert conv["best_on_grid_edge"] == []
    notch = fair["notch"]
    assert set(notch["best_on_grid_edge"]) == set(FAIR_GRID)  # every coordinate at an end, none 0


def test_robustness_grid_changes_only_the_named_parameters() -> None:
    from ddrobot import scenario as sc
    from ddrobot.reproduce import robustness_jobs

    base = sc.load()
    jobs, rows = robustness_jobs(base)
    assert len(rows) == 10 and len(jobs) == 20
    heavy = next(j for j in jobs if j.name == "payload 0.5 kg, mode 15 Hz|model-correction")
    s = heavy.scenario
    assert s["plant"]["payload"] == {
        "mass": 0.5,
        "inertia": pytest.approx(2.5e-3),
        "offset": 0.0,
        "use_urdf": False,
    }
    assert s["plant"]["flex"]["frequency_hz"] == 15.0 and s["controller"]["feedback"] == "model-correction"
    assert s["controller"]["model"] == base["controller"]["model"]  # the payload stays unknown
    rotational = next(j for j in jobs if j.name.startswith("rotational") and j.name.endswith("conventional"))
    assert rotational.scenario["trajectory"]["kind"] == "rotational"
    assert rotational.scenario["trajectory"]["direction_end"] == pytest.approx(np.pi / 2)
