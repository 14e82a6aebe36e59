"""Result folders (docs/results.md): metrics.json, timeseries.parquet, scenario.toml.

Every file is written to a temporary name and renamed; ``metrics.json`` (the file that marks a
folder as a result) is written last, so an interrupted run never leaves a folder that looks
complete.
"""

from __future__ import annotations

import json
import os
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ddrobot.atomic import atomic_write
from ddrobot.errors import InputError
from ddrobot.scenario import to_toml

__all__ = [
    "SCHEMA",
    "is_result",
    "read_metrics",
    "read_scenario",
    "read_timeseries",
    "write_json",
    "write_result",
]

SCHEMA = "ddrobot.result/1"
METRICS, TIMESERIES, SCENARIO = "metrics.json", "timeseries.parquet", "scenario.toml"


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(type(obj))


def write_json(path: Path, data: Any) -> None:
    """Atomic JSON write; NaN is never written (null instead, docs/results.md)."""
    text = json.dumps(data, indent=2, default=_json_default, allow_nan=False)
    atomic_write(path, lambda p: p.write_text(text + "\n"))


def write_result(
    out: str | os.PathLike[str], metrics: dict[str, Any], timeseries: pd.DataFrame, scenario: dict[str, Any]
) -> Path:
    """Write a result folder; metrics.json last."""
    folder = Path(out)
    (folder / METRICS).unlink(missing_ok=True)
    atomic_write(folder / TIMESERIES, lambda p: timeseries.to_parquet(p, index=False))
    atomic_write(folder / SCENARIO, lambda p: p.write_text(to_toml(scenario)))
    write_json(folder / METRICS, {"schema": SCHEMA, **metrics})
    return folder


def is_result(folder: str | os.PathLike[str]) -> bool:
    """True when ``folder`` holds a complete result."""
    p = Path(folder) / METRICS
    if not p.is_file():
        return False
    try:
        return json.loads(p.read_text()).get("schema") == SCHEMA
    except (json.JSONDecodeError, UnicodeDecodeError, AttributeError):
        return False


def read_metrics(folder: str | os.PathLike[str]) -> dict[str, Any]:
    """metrics.json of a result folder (InputError if the folder is not a result)."""
    if not is_result(folder):
        raise InputError(f"result: {str(folder)!r} is not a ddrobot result folder (no valid {METRICS})")
    return json.loads((Path(folder) / METRICS).read_text())


def read_timeseries(folder: str | os.PathLike[str]) -> pd.DataFrame:
    """timeseries.parquet of a result folder."""
    read_metrics(folder)
    p = Path(folder) / TIMESERIES
    if not p.is_file():
        raise InputError(f"result: {str(folder)!r} has no {TIMESERIES}")
    try:
        return pd.read_parquet(p)
    except Exception as exc:  # pyarrow's errors for a truncated or foreign file
        reason = type(exc).__name__
        raise InputError(f"result: {str(p)!r} is not a readable Parquet file ({reason})") from None


def read_scenario(folder: str | os.PathLike[str]) -> dict[str, Any]:
    """The resolved scenario saved with a result."""
    p = Path(folder) / SCENARIO
    if not p.is_file():
        raise InputError(f"result: {str(folder)!r} has no {SCENARIO}")
    try:
        return tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"result: {str(p)!r} is not valid TOML ({exc})") from None
