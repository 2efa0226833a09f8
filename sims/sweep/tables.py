"""A sweep's tables: one point's summary row (:func:`summary_row`, the columns of
:data:`SUMMARY_COLUMNS`), ``summary.csv`` (:func:`write_summary_csv`), the per-trajectory Parquet
table of every point (:func:`write_parquet`, :func:`read_results`), and the comparison of two sweeps'
tables (:func:`sweep_differences`). Every file is written to a temporary name and renamed, so a reader
never sees half of one.

pyarrow (a heavy import) is imported when a table is read or written, not with this module, so the
command line's parser and the commands that write no table do without it.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np

from pe_jax.spec import RunSpec
from sims.stats import escape_times, kaplan_meier, km_quantile, provenance

#: Columns of ``summary.csv``, in order. Escape-time quantiles are over the trajectories that escaped
#: (conditional on escape, in time units: steps·dt); ``km_median_escape_time`` is the unconditional
#: Kaplan–Meier median (empty when fewer than half escape within the horizon T·dt). The last four
#: are the run's provenance (:data:`sims.stats.PROVENANCE_KEYS`, with ``map``): every row says which
#: map (its SHA-256), which pe-jax, which starts and which geodesic mode it comes from.
SUMMARY_COLUMNS = (
    "map", "ratio", "vp", "ve", "evader", "pursuer", "n", "escaped", "escape_prob", "ci_low", "ci_high",
    "median_escape_time", "q10_escape_time", "q25_escape_time", "q75_escape_time", "q90_escape_time",
    "km_median_escape_time", "s_empty_rate", "los_lost", "seed", "steps", "dt", "horizon",
    "escaped_type1", "escape_prob_type1", "ci_low_type1", "ci_high_type1",
    "escaped_type2", "escape_prob_type2", "ci_low_type2", "ci_high_type2",
    "start_in_s", "escaped_in_s_before", "s_empty_first_region", "s_empty_first_threat",
    "start_guarded", "counterexamples", "s_empty_first_guard", "guard",
    "map_sha256", "pe_jax_version", "starts", "geodesic",
)


def summary_row(map_name: str, r: float, evader: str, pursuer: str, results: dict, spec: RunSpec,
                summary: dict, *, map_sha256: str) -> dict:
    """The summary row of point (r, evader, pursuer): ``summary`` is :func:`sims.stats.summarise`'s
    of its ``results`` under ``spec``, on the map ``map_name`` of SHA-256 ``map_sha256``."""
    q = summary["time_to_escape"]
    t, ev = escape_times(results, spec.dt, spec.steps)
    kt, ks, _ = kaplan_meier(t, ev)

    def f(x):
        return None if x is None else float(x)

    def ft(x):  # times are steps·dt: drop the float noise of the product (2.7750000000000004 → 2.775)
        return None if x is None else round(float(x), 10)

    return {
        "map": map_name, "ratio": float(r), "vp": float(spec.vp), "ve": float(spec.ve), "evader": evader,
        "pursuer": pursuer, "n": int(summary["n"]), "escaped": int(summary["escaped"]),
        "escape_prob": f(summary["escape_prob"]), "ci_low": f(summary["ci_low"]), "ci_high": f(summary["ci_high"]),
        "median_escape_time": ft(q["q50"]), "q10_escape_time": ft(q["q10"]), "q25_escape_time": ft(q["q25"]),
        "q75_escape_time": ft(q["q75"]), "q90_escape_time": ft(q["q90"]),
        "km_median_escape_time": ft(km_quantile(kt, ks, 0.5)), "s_empty_rate": f(summary["s_empty_rate"]),
        "los_lost": int(summary["los_lost"]), "seed": int(spec.seed), "steps": int(spec.steps),
        "dt": float(spec.dt), "horizon": float(spec.steps * spec.dt),
        **{f"{k}_{kind}": f(v) if k != "escaped" else int(v)
           for kind, share in summary["by_kind"].items() for k, v in share.items()},
        "start_in_s": int(summary["start_in_s"]), "escaped_in_s_before": int(summary["escaped_in_s_before"]),
        **{f"s_empty_first_{c}": int(v) for c, v in summary["first_s_empty_cause"].items()},
        "start_guarded": int(summary["start_guarded"]), "counterexamples": int(summary["counterexamples"]),
        "guard": spec.guard,
        **provenance(spec, map_name, map_sha256),
    }


def write_summary_csv(path: Path, rows: list[dict]) -> None:
    """Tidy CSV of ``rows`` with :data:`SUMMARY_COLUMNS` (None → empty cell; floats as shortest repr)."""
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    with tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(SUMMARY_COLUMNS)
        for r in rows:
            w.writerow(["" if r.get(c) is None else r[c] for c in SUMMARY_COLUMNS])
    os.replace(tmp, path)


def write_parquet(path: Path, results: dict, metadata: dict | None = None) -> None:
    """A point's per-trajectory table: a ``trajectory`` index column, then every column of ``results``;
    ``metadata`` (str → str, :func:`sims.stats.table_metadata`) goes into its schema."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    cols = {"trajectory": np.arange(len(results["escaped"])), **{k: np.asarray(v) for k, v in results.items()}}
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    pq.write_table(pa.table(cols, metadata=metadata), tmp)
    os.replace(tmp, path)


def read_results(path: Path) -> dict:
    """The ``escaped`` and ``escape_step`` columns of a point's table (what the survival plot needs)."""
    import pyarrow.parquet as pq

    tab = pq.read_table(path, columns=["escaped", "escape_step"])
    return {c: tab.column(c).to_numpy() for c in ("escaped", "escape_step")}


def same_values(x, y) -> bool:
    """Equal arrays, NaN equal to NaN in float columns (``slack_before_escape`` is NaN without an escape)."""
    x, y = np.asarray(x), np.asarray(y)
    return np.array_equal(x, y, equal_nan=x.dtype.kind == "f" and y.dtype.kind == "f")


def different_columns(a, b) -> list[str]:
    """The columns in which two tables (pyarrow Tables or dicts of columns) differ; NaN equals NaN
    (pyarrow's ``Table.equals`` does not say so). Columns in only one of them count as different."""
    cols = lambda t: {c: (t.column(c).to_numpy() if hasattr(t, "column") else t[c])  # noqa: E731
                      for c in (t.column_names if hasattr(t, "column_names") else t)}
    ca, cb = cols(a), cols(b)
    return sorted(set(ca) ^ set(cb)) + [c for c in ca if c in cb and not same_values(ca[c], cb[c])]


def sweep_differences(a, b) -> list[str]:
    """Where the results of two sweep directories differ: ``summary.csv`` (byte for byte) and every
    per-trajectory table under ``runs/`` (the same tables, the same columns, every value equal).
    Empty when they are identical, as two executors' sweeps of one job must be."""
    import pyarrow.parquet as pq

    a, b = Path(a), Path(b)
    out = [] if (a / "summary.csv").read_bytes() == (b / "summary.csv").read_bytes() else ["summary.csv"]
    tables = [sorted(p.relative_to(d) for p in (d / "runs").rglob("*.parquet")) for d in (a, b)]
    if tables[0] != tables[1]:
        out.append(f"tables: {sorted(map(str, set(tables[0]) ^ set(tables[1])))} in only one")
    for rel in sorted(set(tables[0]) & set(tables[1])):
        ta, tb = pq.read_table(a / rel), pq.read_table(b / rel)
        if ta.column_names != tb.column_names:
            out.append(f"{rel}: columns {ta.column_names} vs {tb.column_names}")
            continue
        out += [f"{rel}: {c}" for c in different_columns(ta, tb)]
    return out
