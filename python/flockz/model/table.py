"""Tables of runs: grid aggregation and CSV, one convention for every command and campaign.

A study's runs are rows of dicts (the grid coordinates, the seed, the run's summary figures).
:func:`aggregate` groups them by grid point and gives each figure its mean, sample standard
deviation (``ddof = 1``), standard error, count and extremes, NaNs skipped;
:func:`write_csv` / :func:`read_csv` store rows with floats at full precision.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np


def summarize_records(records: Iterable[Mapping[str, Any]], keys: Sequence[str]) -> dict[str, float]:
    """Mean, standard deviation, standard error, count, minimum and maximum of each key over
    records (NaNs skipped): columns ``<key>_mean``, ``_std``, ``_sem``, ``_n``, ``_min``, ``_max``."""
    rows = list(records)
    out: dict[str, float] = {}
    for k in keys:
        a = np.array([float(r[k]) for r in rows], dtype=float)
        a = a[np.isfinite(a)]
        out[f"{k}_mean"] = float(a.mean()) if a.size else math.nan
        out[f"{k}_std"] = float(a.std(ddof=1)) if a.size > 1 else math.nan
        out[f"{k}_sem"] = float(a.std(ddof=1) / math.sqrt(a.size)) if a.size > 1 else math.nan
        out[f"{k}_n"] = float(a.size)
        out[f"{k}_min"] = float(a.min()) if a.size else math.nan
        out[f"{k}_max"] = float(a.max()) if a.size else math.nan
    return out


def aggregate(rows: Iterable[Mapping[str, Any]], by: Sequence[str], keys: Sequence[str]
              ) -> list[dict[str, Any]]:
    """One row per distinct value of the ``by`` columns, in sorted order: those values, ``runs``
    (the rows of the point) and :func:`summarize_records` of ``keys``."""
    groups: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r[b] for b in by), []).append(r)
    out = []
    for point, members in sorted(groups.items()):
        row: dict[str, Any] = dict(zip(by, point, strict=True))
        row["runs"] = len(members)
        row.update(summarize_records(members, keys))
        out.append(row)
    return out


def write_csv(path: str | Path, rows: Sequence[Mapping[str, Any]]) -> Path:
    """Rows of dicts as CSV; columns in first-seen order; floats written with repr precision."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cols: list[str] = []
    for r in rows:
        cols.extend(k for k in r if k not in cols)
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: _cell(v) for k, v in r.items()})
    return path


def _cell(v: Any) -> Any:
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, np.integer):
        return int(v)
    return v


def read_csv(path: str | Path) -> list[dict[str, Any]]:
    """A CSV written by :func:`write_csv`; numbers become floats, the rest stays text."""
    with Path(path).open(newline="", encoding="utf-8") as fh:
        return [{k: _parse(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def _parse(v: str) -> Any:
    try:
        return float(v)
    except ValueError:
        return v
