"""The outputs of ``ddrobot tune`` from its studies: history.parquet, tuning.json, best/<variant>.toml,
pareto.png, history.png and summary.html (docs/tuning.md).

Figures are matplotlib ``Figure`` objects of their own (no pyplot state) written as PNG beside
``summary.html``, which shows them.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ddrobot import scenario as sc
from ddrobot.atomic import atomic_write, atomic_write_text
from ddrobot.html_page import fmt, page, table, text
from ddrobot.results import write_json
from ddrobot.tune_spec import SCHEMA
from ddrobot.urdf_io import BUNDLED_URDF

if TYPE_CHECKING:
    import optuna
    import pandas as pd
    from matplotlib.figure import Figure

    from ddrobot.tune_spec import TuneSpec

__all__ = ["best_trials", "history_figure", "history_table", "pareto_figure", "pareto_front", "write_outputs"]

HISTORY, TUNING, BEST = "history.parquet", "tuning.json", "best"
PARETO_PNG, HISTORY_PNG, SUMMARY = "pareto.png", "history.png", "summary.html"
RESULT_FIELDS = (
    "feasible", "failed", "failed_case", "failed_value", "objective", "phase_margin_min_deg",
    "gain_margin_min_db", "sensitivity_peak_max_db", "spectral_radius_max", "saturated_fraction_max",
    "worst_case", "simulated", "message", "wall_time_s",
)  # fmt: skip


def history_table(spec: TuneSpec, studies: dict[str, optuna.Study]) -> pd.DataFrame:
    """Every trial of every variant (queued ones left out): ``variant``, ``number``, ``state``
    (COMPLETE, FAIL for one an interrupt cut off, RUNNING), the fields of its result (feasible,
    failed constraint, its case and value, objective, margins over the cases, ...), one
    ``violation.<constraint>`` column per constraint (> 0: violated), ``retry_of`` and one column
    per tuned key (NaN where a variant does not tune it)."""
    import pandas as pd
    from optuna.trial import TrialState

    rows = []
    for variant, study in studies.items():
        for trial in study.get_trials(deepcopy=False):
            if trial.state == TrialState.WAITING:
                continue
            result = trial.user_attrs.get("result", {})
            row: dict[str, Any] = {"variant": variant, "number": trial.number, "state": trial.state.name}
            row.update({k: result.get(k) for k in RESULT_FIELDS})
            row["feasible"] = bool(row["feasible"])
            row.update({f"violation.{k}": v for k, v in result.get("violations", {}).items()})
            row["retry_of"] = trial.user_attrs.get("retry_of")
            row.update({p.key: trial.params.get(p.key) for p in spec.parameters})
            rows.append(row)
    frame = pd.DataFrame(rows, columns=None if rows else ["variant", "number", "state", *RESULT_FIELDS])
    for column in ("failed", "message"):
        frame[column] = frame[column].astype("string")
    return frame


def best_trials(history: pd.DataFrame) -> dict[str, pd.Series | None]:
    """Per variant, the finished feasible trial of the smallest objective (the first of equals)."""
    out: dict[str, pd.Series | None] = {}
    for variant, rows in history.groupby("variant", sort=False):
        ok = rows[(rows["state"] == "COMPLETE") & rows["feasible"]]
        out[str(variant)] = None if ok.empty else ok.sort_values(["objective", "number"]).iloc[0]
    return out


def pareto_front(robustness: np.ndarray, objective: np.ndarray) -> np.ndarray:
    """Indices of the points no other point beats on both: larger ``robustness``, smaller
    ``objective`` (ties kept once), ordered by decreasing robustness."""
    order = np.lexsort((objective, -robustness))
    front, best = [], np.inf
    for i in order:
        if objective[i] < best:
            front.append(i)
            best = objective[i]
    return np.asarray(front, dtype=int)


def _value(x: Any) -> Any:
    """A table cell as JSON: NaN and missing become None, numpy scalars plain numbers."""
    import pandas as pd

    if x is None or x is pd.NA or (isinstance(x, float) and np.isnan(x)):
        return None
    return _value(x.item()) if isinstance(x, np.generic) else x


def _variant_summary(spec: TuneSpec, variant: str, rows: pd.DataFrame, best: Any, study: Any) -> dict:
    done = rows[rows["state"] == "COMPLETE"]
    failed = done.loc[~done["feasible"], "failed"].value_counts()
    entry: dict[str, Any] = {
        "trials": int(len(done)), "feasible": int(done["feasible"].sum()),
        "failed_constraints": {str(k): int(v) for k, v in failed.items()},
        "best_trial": None, "params": None, "scenario": None, "cases": None, "worst_case": None,
    }  # fmt: skip
    for key in RESULT_FIELDS[4:10]:
        entry[key] = None
    if best is None:
        return entry
    trial = study.get_trials(deepcopy=False)[int(best["number"])]
    result = trial.user_attrs["result"]
    entry.update({k: _value(best[k]) for k in RESULT_FIELDS[4:10]})
    entry["best_trial"] = int(best["number"])
    entry["params"] = {p.key: trial.params[p.key] for p in spec.tuned(variant)}
    entry["scenario"] = f"{BEST}/{variant}.toml"
    cases = spec.cases
    entry["cases"] = [{**cases[i].params, **record} for i, record in enumerate(result["cases"])]
    if result.get("worst_case") is not None:
        entry["worst_case"] = {"index": result["worst_case"], **cases[result["worst_case"]].params}
    return entry


def _ratio(variants: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    mc = variants.get("model-correction", {}).get("objective")
    others = {k: v["objective"] for k, v in variants.items() if k != "model-correction" and v["objective"]}
    if mc is None or not others:
        return None
    name = min(others, key=others.__getitem__)
    return {"best_other": name, "ratio": mc / others[name]}


def _scenario_file(spec: TuneSpec, variant: str, entry: dict[str, Any]) -> str:
    """best/<variant>.toml: the nominal scenario with the variant's best parameters."""
    scenario = spec.scenario(variant, entry["params"])
    if scenario["robot"]["urdf"] == str(BUNDLED_URDF):
        scenario["robot"]["urdf"] = ""  # the bundled robot, wherever this clone is
    head = (
        f"# ddrobot tune: the best feasible parameters of {variant} (trial {entry['best_trial']}) on the "
        f"nominal plant\n# ({spec.objective.aggregate} {spec.objective.metric} over the "
        f"{len(spec.cases)} cases = {entry['objective']:.6g}, "
        f"min phase margin {fmt(entry['phase_margin_min_deg'])} deg, "
        f"max Ms {fmt(entry['sensitivity_peak_max_db'])} dB)\n"
    )
    return head + sc.to_toml(scenario)


def _figure(width: float, height: float) -> Figure:
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height))


def _save(fig: Figure, path: Path) -> None:
    for ax in fig.axes:
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    atomic_write(path, lambda p: fig.savefig(p, dpi=100, format="png"))


def _colour(variant: str) -> Any:
    from ddrobot.figures import VARIANT_COLOURS

    return VARIANT_COLOURS.get(variant)


def pareto_figure(history: pd.DataFrame, spec: TuneSpec, path: Path) -> None:
    """pareto.png: each trial's objective against its smallest phase margin over the cases, per
    variant; feasible filled, infeasible hollow, each variant's Pareto front (of the feasible
    trials) joined by a line."""
    fig = _figure(8.5, 5.5)
    ax = fig.add_subplot()
    done = history[(history["state"] == "COMPLETE") & history["objective"].notna()
                   & history["phase_margin_min_deg"].notna()]  # fmt: skip
    for variant in spec.variants:
        rows = done[done["variant"] == variant]
        colour = _colour(variant)
        ok, bad = rows[rows["feasible"]], rows[~rows["feasible"]]
        skipped = int(((history["variant"] == variant) & (history["state"] == "COMPLETE")
                       & ~history["simulated"].fillna(False).astype(bool)).sum())  # fmt: skip
        ax.scatter(bad["phase_margin_min_deg"], bad["objective"], s=14, facecolors="none", edgecolors=colour,
                   alpha=0.5, lw=0.7)  # fmt: skip
        label = f"{variant}: {len(ok)} feasible, {len(bad)} infeasible simulated, {skipped} not simulated"
        ax.scatter(ok["phase_margin_min_deg"], ok["objective"], s=16, color=colour, alpha=0.8, label=label)
        if len(ok):
            front = pareto_front(ok["phase_margin_min_deg"].to_numpy(float), ok["objective"].to_numpy(float))
            ax.step(ok["phase_margin_min_deg"].to_numpy()[front], ok["objective"].to_numpy()[front],
                    where="post", color=colour, lw=1.2)  # fmt: skip
    if spec.constraints.phase_margin_deg is not None:
        ax.axvline(spec.constraints.phase_margin_deg, color="k", ls="--", lw=0.8)
    if len(done) and (done["objective"] > 0).all():
        ax.set_yscale("log")
    ax.set_xlabel("smallest phase margin over the cases and motors [deg]")
    ax.set_ylabel(f"{spec.objective.aggregate} {spec.objective.metric} over the cases")
    ax.set_title("Performance against robustness (filled: feasible; line: Pareto front; dashed: bound)")
    ax.legend(fontsize=7)
    _save(fig, path)


def history_figure(history: pd.DataFrame, spec: TuneSpec, path: Path) -> None:
    """history.png: the best feasible objective so far against the trial number, per variant."""
    fig = _figure(8.5, 4.5)
    ax = fig.add_subplot()
    for variant in spec.variants:
        rows = history[(history["variant"] == variant) & (history["state"] == "COMPLETE")].sort_values(
            "number"
        )
        values = rows["objective"].where(rows["feasible"]).to_numpy(float)
        best = np.fmin.accumulate(np.where(np.isnan(values), np.inf, values)) if len(values) else values
        shown = np.isfinite(best)
        ax.plot(rows["number"].to_numpy()[shown], best[shown], color=_colour(variant), label=variant,
                drawstyle="steps-post")  # fmt: skip
    if ax.lines and all((line.get_ydata() > 0).all() for line in ax.lines):
        ax.set_yscale("log")
    ax.set_xlabel("trial")
    ax.set_ylabel(f"best feasible {spec.objective.metric}")
    ax.set_title("Optimization history: best feasible objective so far")
    if ax.lines:
        ax.legend(fontsize=8)
    _save(fig, path)


def _summary_html(spec: TuneSpec, summary: dict[str, Any]) -> str:
    obj, variants = summary["objective"], summary["variants"]
    limits = ", ".join(f"{k} = {fmt(v)}" for k, v in summary["constraints"].items()) or "none"
    body = [
        f"<h1>{text(spec.description or 'Robust tuning')}</h1>",
        f"<p>Objective: the {text(obj['aggregate'])} of <code>{text(obj['metric'])}</code> over "
        f"{len(spec.cases)} plant cases; constraints in every case: {text(limits)}. Sampler "
        f"{text(spec.sampler)}, {spec.trials} trials per variant"
        + ("" if summary["complete"] else " (<b class='fail'>interrupted: not complete</b>)")
        + ".</p>",
    ]
    header = ["variant", f"{text(obj['aggregate'])} objective", "min PM [deg]", "min GM [dB]", "max Ms [dB]",
              "max |z|", "feasible / trials", "best trial", "scenario"]  # fmt: skip
    rows = [
        [text(name), fmt(v["objective"], digits=4), fmt(v["phase_margin_min_deg"]),
         fmt(v["gain_margin_min_db"]), fmt(v["sensitivity_peak_max_db"]),
         fmt(v["spectral_radius_max"], digits=5),
         f"{v['feasible']} / {v['trials']}", fmt(v["best_trial"]), text(v["scenario"] or "—")]
        for name, v in variants.items()
    ]  # fmt: skip
    body.append(table(header, rows, left=(0, 8)))
    ratio = summary["model_correction_vs_best_other"]
    if ratio is not None:
        other = text(ratio["best_other"])
        body.append(f"<p class='headline'>model correction / best other variant ({other}): "
                    f"<b>{fmt(ratio['ratio'])}</b></p>")  # fmt: skip
    keys = [p.key for p in spec.parameters]
    body.append("<h2>Best parameters (nominal plant: best/&lt;variant&gt;.toml)</h2>")
    body.append(table(["variant", *map(text, keys)],
                      [[text(n), *(fmt((v["params"] or {}).get(k), digits=4) for k in keys)]
                       for n, v in variants.items()]))  # fmt: skip
    reasons = sorted({r for v in variants.values() for r in v["failed_constraints"]})
    if reasons:
        body.append("<h2>Infeasible trials by the first constraint they failed</h2>")
        body.append(table(["variant", *map(text, reasons)],
                          [[text(n), *(str(v["failed_constraints"].get(r, 0)) for r in reasons)]
                           for n, v in variants.items()]))  # fmt: skip
    body.append(f'<h2>Performance against robustness</h2><img src="{PARETO_PNG}" alt="Pareto plot">')
    body.append(f'<h2>Optimization history</h2><img src="{HISTORY_PNG}" alt="history">')
    keys = list(spec.cases[0].params)
    body.append("<h2>Plant cases: the best trial of each variant in each case</h2>")
    names = [n for n, v in variants.items() if v["cases"]]
    rows = [
        [str(i), *(text(c.params[k]) for k in keys),
         *(fmt(variants[n]["cases"][i].get("objective"), digits=4) for n in names),
         *(fmt(variants[n]["cases"][i].get("phase_margin_deg")) for n in names)]
        for i, c in enumerate(spec.cases)
    ]  # fmt: skip
    header = ["case", *map(text, keys), *(f"{text(n)} objective" for n in names),
              *(f"{text(n)} PM [deg]" for n in names)]  # fmt: skip
    body.append(table(header, rows))
    return page(spec.description or "Robust tuning", body)


def write_outputs(
    folder: Path, spec: TuneSpec, studies: dict[str, optuna.Study], complete: bool
) -> dict[str, Any]:
    """Write history.parquet, tuning.json, best/<variant>.toml, the figures and (when ``complete``)
    summary.html last; returns the tuning.json content."""

    history = history_table(spec, studies)
    atomic_write(folder / HISTORY, lambda p: history.to_parquet(p, index=False))
    best = best_trials(history)
    variants = {
        v: _variant_summary(spec, v, history[history["variant"] == v], best.get(v), studies[v])
        for v in spec.variants
    }
    summary = {
        "schema": SCHEMA, "complete": complete, "description": spec.description,
        "objective": {"metric": spec.objective.metric, "aggregate": spec.objective.aggregate},
        "constraints": {n: getattr(spec.constraints, n) for n in spec.constraints.names[:-1]},
        "trials_per_variant": max([spec.trials, *(v["trials"] for v in variants.values())]),  # rerun: fewer
        "sampler": spec.sampler,
        "parameters": {p.key: {"low": p.low, "high": p.high, "log": p.log, "variants": list(p.variants)}
                       for p in spec.parameters},
        "cases": [c.params for c in spec.cases],
        "variants": variants, "model_correction_vs_best_other": _ratio(variants),
    }  # fmt: skip
    for variant, entry in variants.items():
        path = folder / BEST / f"{variant}.toml"
        if entry["params"] is None:
            path.unlink(missing_ok=True)
        else:
            atomic_write_text(path, _scenario_file(spec, variant, entry))
    pareto_figure(history, spec, folder / PARETO_PNG)
    history_figure(history, spec, folder / HISTORY_PNG)
    write_json(folder / TUNING, summary)
    if complete:
        atomic_write_text(folder / SUMMARY, _summary_html(spec, summary))
    return summary
