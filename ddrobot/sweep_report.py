"""``summary.html`` of a sweep: metric vs parameter per variant (1-D), heat maps (2-D), best cases.

Only ``ok`` cases enter plots and the best-case table; repeats (seeds) are averaged. The plot
parameters are the sweep's numeric axes that are not variants: one gives a line per variant, two a
heat map per variant, more a line per variant against each parameter (mean over the others), none
a bar per variant. Figures are matplotlib PNGs embedded in base64, so the file stands alone.
"""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from ddrobot.atomic import atomic_write_text
from ddrobot.errors import InputError
from ddrobot.html_page import fmt, page, table, text
from ddrobot.sweep_spec import DEFAULT_METRICS

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from ddrobot.sweep_spec import Axis, SweepSpec

VARIANT = "variant"  # the column holding each row's variant label
LOG_SPAN = 20.0  # a metric (or an axis) spanning more than this factor is drawn on a log scale
PLATEAU_GAIN = 0.10  # a metric "stops improving" where each further step gains less than 10 %

def _fmt(value: Any) -> str:
    return fmt(value, digits=4)


def _html_table(frame: pd.DataFrame) -> str:
    header = [text(c) for c in frame.columns]
    return table(header, [[text(_fmt(v)) for v in row] for row in frame.itertuples(index=False)], left=())


def _figure(width: float, height: float) -> Figure:
    """A figure of its own (no pyplot state: a notebook's backend is left alone)."""
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height))


def _png(fig: Figure) -> str:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90, bbox_inches="tight")
    return f'<img alt="figure" src="data:image/png;base64,{base64.b64encode(buffer.getvalue()).decode()}">'


def _axis_label(axis: Axis) -> str:
    """The first key, and the keys zipped with it."""
    return axis.name + (f" (with {', '.join(axis.keys[1:])})" if len(axis.keys) > 1 else "")


def _log_scale(values: pd.Series) -> bool:
    v = values.dropna()
    return bool(len(v)) and bool((v > 0).all()) and float(v.max()) > LOG_SPAN * float(v.min())


def _variant_labels(frame: pd.DataFrame, keys: tuple[str, ...]) -> pd.Series:
    def label(row: pd.Series) -> str:
        parts = [str(row[k]) if isinstance(row[k], str) else f"{k}={_fmt(row[k])}" for k in keys]
        return ", ".join(parts) or "all cases"

    return frame.apply(label, axis=1) if len(frame) else pd.Series([], dtype=str)


def _line_figure(ok: pd.DataFrame, axis: Axis, metric: str) -> Figure:
    fig = _figure(6.4, 3.8)
    ax = fig.subplots()
    for variant, rows in ok.groupby(VARIANT, sort=False):
        mean = rows.groupby(axis.name)[metric].mean()
        ax.plot(mean.index, mean.to_numpy(), "o-", label=variant)
    ax.set_xlabel(_axis_label(axis))
    ax.set_ylabel(metric)
    if _log_scale(ok[metric]):
        ax.set_yscale("log")
    if _log_scale(pd.Series([p[0] for p in axis.points], dtype=float)):
        ax.set_xscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small")
    return fig


def _bar_figure(ok: pd.DataFrame, metric: str) -> Figure:
    mean = ok.groupby(VARIANT, sort=False)[metric].mean()
    fig = _figure(6.4, 3.8)
    ax = fig.subplots()
    ax.bar(range(len(mean)), mean.to_numpy())
    ax.set_xticks(range(len(mean)), mean.index, rotation=20, ha="right")
    ax.set_ylabel(metric)
    if _log_scale(mean):
        ax.set_yscale("log")
    return fig


def _heat_figure(
    ok: pd.DataFrame, rows_axis: Axis, cols_axis: Axis, metric: str, variants: list[str]
) -> Figure:
    from matplotlib.colors import LogNorm, Normalize

    ys = [p[0] for p in rows_axis.points]
    xs = [p[0] for p in cols_axis.points]
    grids = {
        v: ok[ok[VARIANT] == v]
        .pivot_table(index=rows_axis.name, columns=cols_axis.name, values=metric, aggfunc="mean")
        .reindex(index=ys, columns=xs)
        .to_numpy(dtype=float)
        for v in variants
    }
    values = pd.Series(np.concatenate([g.ravel() for g in grids.values()]))
    finite = values.dropna()
    norm = (LogNorm if _log_scale(values) else Normalize)(
        vmin=float(finite.min()) if len(finite) else None, vmax=float(finite.max()) if len(finite) else None
    )
    fig = _figure(4.6 * len(variants) + 1.2, 3.9)
    axes = fig.subplots(1, len(variants), squeeze=False)
    for ax, (variant, z) in zip(axes[0], grids.items(), strict=True):
        image = ax.imshow(z, origin="lower", aspect="auto", norm=norm, cmap="viridis")
        ax.set_xticks(range(len(xs)), [_fmt(x) for x in xs])
        ax.set_yticks(range(len(ys)), [_fmt(y) for y in ys])
        ax.set_xlabel(_axis_label(cols_axis))
        ax.set_ylabel(_axis_label(rows_axis))
        ax.set_title(variant, fontsize="medium")
        for (i, j), value in np.ndenumerate(z):
            ax.text(
                j,
                i,
                "×" if np.isnan(value) else f"{value:.3g}",
                ha="center",
                va="center",
                fontsize="x-small",
                color="white" if np.isnan(value) else "black",
                bbox={"facecolor": "white", "alpha": 0.5, "pad": 1, "linewidth": 0},
            )
    fig.colorbar(image, ax=axes[0].tolist(), label=metric)
    return fig


def _figures(ok: pd.DataFrame, sweep: SweepSpec, metrics: list[str]) -> list[str]:
    params = sweep.parameter_axes
    if len(params) == 2:
        variants = list(dict.fromkeys(ok[VARIANT]))
        return [_png(_heat_figure(ok, params[0], params[1], m, variants)) for m in metrics]
    if not params:
        return [_png(_bar_figure(ok, m)) for m in metrics]
    return [_png(_line_figure(ok, axis, m)) for m in metrics for axis in params]


def plateau(values: pd.Series, gain: float = PLATEAU_GAIN) -> Any:
    """The first parameter value (index, ascending) from which every further step improves (lowers)
    ``values`` by less than ``gain`` (relative); None if it still improves at the last step."""
    v = values.sort_index().dropna()
    if len(v) < 2:
        return None
    gains = (v.to_numpy()[:-1] - v.to_numpy()[1:]) / np.abs(v.to_numpy()[:-1])
    still = np.nonzero(gains >= gain)[0]
    if len(still) and still[-1] == len(gains) - 1:
        return None
    return v.index[still[-1] + 1] if len(still) else v.index[0]


def _plateaus(ok: pd.DataFrame, axis: Axis, metrics: list[str]) -> pd.DataFrame:
    """Per variant and metric: where the metric stops improving along the one parameter axis."""
    rows = []
    for variant, group in ok.groupby(VARIANT, sort=False):
        row = {VARIANT: variant}
        for metric in metrics:
            at = plateau(group.groupby(axis.name)[metric].mean())
            whole = at is not None and float(at).is_integer()
            row[metric] = "still improving" if at is None else _fmt(int(at) if whole else at)
        rows.append(row)
    return pd.DataFrame(rows, columns=[VARIANT, *metrics])


def _best(ok: pd.DataFrame, sweep: SweepSpec, metrics: list[str]) -> pd.DataFrame:
    """The case with the smallest first metric, per variant."""
    key = metrics[0]
    params = [k for a in sweep.parameter_axes for k in a.keys]
    rows = [rows.loc[rows[key].idxmin()] for _, rows in ok.dropna(subset=[key]).groupby(VARIANT, sort=False)]
    return pd.DataFrame(rows, columns=[VARIANT, *metrics, *params, "case_id"])


def render_summary(table: pd.DataFrame, sweep: SweepSpec) -> str:
    """The summary page of a sweep's table (:func:`ddrobot.sweep.load_results`)."""
    ok = table[table["status"] == "ok"].copy()
    wanted = list(sweep.metrics)
    if sweep.metrics == DEFAULT_METRICS:  # the defaults follow the robot: every motor, wafer or tool
        point = "wafer_error_peak_m" if "wafer_error_peak_m" in table.columns else "tool_error_peak_m"
        wanted = [c for c in table.columns if c.startswith("tracking_error_rms.m")] + [point]
    missing = [m for m in wanted if m not in table.columns]
    if missing and len(ok):
        known = ", ".join(c for c in table.columns if c not in sweep.columns)
        raise InputError(
            f"sweep spec summary.metrics: {missing[0]!r} is not a column (results are kept; fix the spec "
            f"and rerun to rebuild the summary); columns: {known}"
        )
    metrics = [m for m in wanted if m in table.columns]
    ok[VARIANT] = _variant_labels(ok, sweep.variants)
    counts = table["status"].value_counts()
    status = ", ".join(f"{counts.get(s, 0)} {s}" for s in ("ok", "diverged", "failed"))
    others = table[table["status"] != "ok"][["case_id", *sweep.columns, "status", "message"]]
    title = sweep.description or "ddrobot sweep"
    parts = [
        f"<h1>{text(title)}</h1>",
        f"<p>{len(table)} cases: {status}. Swept: "
        + html.escape(", ".join(_axis_label(a) for a in sweep.axes) or "nothing")
        + (f"; {sweep.repeats} seeds per point (averaged)" if sweep.repeats > 1 else "")
        + ".</p>",
    ]
    if metrics and len(ok):
        parts += [
            f"<h2>Best case per variant (smallest {html.escape(metrics[0])})</h2>",
            _html_table(_best(ok, sweep, metrics)),
            "<h2>Figures</h2>",
            *_figures(ok, sweep, metrics),
        ]
        if len(sweep.parameter_axes) == 1:
            axis = sweep.parameter_axes[0]
            parts += [
                f"<h2>Where each metric stops improving along {html.escape(_axis_label(axis))}</h2>",
                f"<p>The {html.escape(axis.name)} from which every further step lowers the metric by "
                f"less than {100 * PLATEAU_GAIN:.0f} %.</p>",
                _html_table(_plateaus(ok, axis, metrics)),
            ]
    if len(others):
        parts += ["<h2>Cases that did not finish ok</h2>", _html_table(others)]
    parts += [
        f"<details><summary>Resolved spec</summary><pre>{html.escape(sweep.to_toml())}</pre></details>",
    ]
    return page(title, parts)


def write_summary(table: pd.DataFrame, sweep: SweepSpec, path: Path) -> None:
    """Write ``summary.html`` atomically."""
    atomic_write_text(path, render_summary(table, sweep))
