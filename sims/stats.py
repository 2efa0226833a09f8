"""Statistics of a run's per-trajectory results (the columns of :func:`pe_jax.simulate.run`): the
escape probability with its Wilson interval, escape-time quantiles and the S-empty rate
(:func:`summarise`), the Kaplan–Meier survival of the time to escape (:func:`kaplan_meier`), and
what every results table records of the run it comes from (:func:`provenance`, :func:`table_metadata`).

NumPy only: importing this module does not import JAX.
"""

from __future__ import annotations

import json
import math

import numpy as np

import pe_jax
from pe_jax.spec import ESCAPE_KINDS, S_EMPTY_CAUSES, RunSpec

#: The interval of every escape probability (:func:`wilson_interval`), as summaries name it.
INTERVAL = "Wilson score, 95 %"
#: What every results table carries of the run it comes from (:func:`provenance`): summary.csv rows,
#: the Parquet tables' schema metadata, summary.json.
PROVENANCE_KEYS = ("map", "map_sha256", "pe_jax_version", "starts", "geodesic")


def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval for k successes in n trials (95 % by default)."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, centre - half), min(1.0, centre + half))


def summarise(results: dict[str, np.ndarray], spec: RunSpec) -> dict:
    """Escape probability with its Wilson 95 % interval, split by escape kind (``by_kind``: count,
    probability and interval of type-1 and type-2 escapes), time-to-escape quantiles, S-empty rate
    and its causes, how many trajectories started with P_0 in S(E_0, P_0) (and in the guarded S set),
    escaped right after a step that was not S-empty, and the :func:`counterexamples`."""
    n = len(results["escaped"])
    k = int(results["escaped"].sum())
    lo, hi = wilson_interval(k, n)
    times = results["escape_step"][results["escaped"]] * spec.dt
    q = {f"q{int(p * 100)}": (float(np.quantile(times, p)) if len(times) else None) for p in (0.1, 0.25, 0.5, 0.75, 0.9)}
    live_steps = np.where(results["escaped"], results["escape_step"], spec.steps).sum()
    return {
        "n": n,
        "escaped": k,
        "escape_prob": k / n if n else None,
        "ci_low": lo,
        "ci_high": hi,
        "time_to_escape": q,
        "s_empty_rate": float(results["s_empty_steps"].sum() / max(live_steps, 1)),
        "los_lost": int((results["los_lost_step"] >= 0).sum()),
        "by_kind": {kind: _share(int((results["escape_kind"] == kind).sum()), n) for kind in ESCAPE_KINDS},
        "first_s_empty_cause": {c: int((results["first_s_empty_cause"] == c).sum()) for c in S_EMPTY_CAUSES},
        "start_in_s": int(np.asarray(results["start_in_s"]).sum()),
        "start_guarded": int(np.asarray(results["start_guarded"]).sum()),
        "escaped_in_s_before": int((np.asarray(results["escaped"]) & np.asarray(results["in_s_before_escape"])).sum()),
        "counterexamples": int(counterexamples(results).sum()),
        "guard": spec.guard,
        "interval": INTERVAL,
    }


def counterexamples(results: dict) -> np.ndarray:
    """(n,) bool: escapes the pursuer's S set did not see coming with every slack ≥ 0 the step before
    (``in_s_before_escape`` and ``slack_before_escape ≥ 0``; docs/step.md "Escape accounting"). Under
    the guard these contradict the thesis' guarantee (or show the discretisation)."""
    slack = np.asarray(results["slack_before_escape"], dtype=float)
    with np.errstate(invalid="ignore"):
        return np.asarray(results["escaped"], bool) & np.asarray(results["in_s_before_escape"], bool) & (slack >= 0)


def _share(k: int, n: int) -> dict:
    lo, hi = wilson_interval(k, n)
    return {"escaped": k, "escape_prob": k / n if n else None, "ci_low": lo, "ci_high": hi}


def kaplan_meier(times, events) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Kaplan–Meier estimate of the survival function S(t) = P(T > t).

    ``times`` are event or censoring times, ``events`` True where the event (escape) was observed.
    A subject censored at t is still at risk at t. Returns (t, S, at_risk): t starts at 0 with S = 1,
    then one entry per distinct event time with S just after it (a right-continuous step function)."""
    t = np.asarray(times, dtype=float)
    d = np.asarray(events, dtype=bool)
    if t.shape != d.shape or t.ndim != 1:
        raise ValueError("times and events must be 1-d arrays of the same length")
    ev = np.unique(t[d])
    at_risk = len(t) - np.searchsorted(np.sort(t), ev, side="left")  # #{t_i ≥ u}
    deaths = np.array([np.count_nonzero(d & (t == u)) for u in ev], dtype=float)
    s = np.cumprod(1.0 - deaths / np.maximum(at_risk, 1))
    return (np.concatenate([[0.0], ev]), np.concatenate([[1.0], s]), np.concatenate([[len(t)], at_risk]))


def km_quantile(t: np.ndarray, s: np.ndarray, p: float = 0.5) -> float | None:
    """Least time at which the Kaplan–Meier survival is at most 1 − p (None if it never gets there)."""
    hit = np.nonzero(s <= 1.0 - p + 1e-12)[0]
    return float(t[hit[0]]) if len(hit) else None


def escape_times(results: dict, dt: float, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """(time, escaped) per trajectory: escape_step·dt, or censored at the horizon steps·dt."""
    escaped = np.asarray(results["escaped"], dtype=bool)
    t = np.where(escaped, np.asarray(results["escape_step"], dtype=float) * dt, steps * dt)
    return t, escaped


def starts_label(spec: RunSpec) -> str:
    """How the run's start states were drawn, in one word or two: a mode of
    :data:`pe_jax.spec.START_MODES`, ``scenario NAME`` or ``fixed EX,EY,PX,PY``."""
    if spec.start is not None:
        return "fixed " + ",".join(f"{float(x):g}" for pt in spec.start for x in pt)
    if spec.scenario is not None:
        return f"scenario {spec.scenario}"
    return spec.starts


def provenance(spec: RunSpec, map_name: str, map_sha256: str) -> dict:
    """The keys of :data:`PROVENANCE_KEYS` for a run of ``spec`` on the map: its name and SHA-256,
    the pe-jax version, how the starts were drawn (:func:`starts_label`) and the geodesic mode."""
    return {"map": map_name, "map_sha256": map_sha256, "pe_jax_version": pe_jax.__version__,
            "starts": starts_label(spec), "geodesic": spec.geodesic}


def run_record(spec: RunSpec, map_spec, tensors_meta: dict | None = None) -> dict:
    """What identifies a run of ``spec`` on the map (a MapSpec), as ``summary.json`` records it:
    the :func:`provenance`, the map's source, the JAX version, every parameter, the seed and (when
    given) the map tensors' metadata. The one record simulate, the Python API and the exports share."""
    import jax  # the kernel's version: numbers may differ between JAX releases

    rec = {**provenance(spec, map_spec.name, map_spec.sha256), "map_source": str(map_spec.source),
           "jax_version": jax.__version__, "parameters": spec.as_dict(), "seed": spec.seed}
    if tensors_meta is not None:
        rec["tensors"] = tensors_meta
    return rec


def table_metadata(spec: RunSpec, map_name: str, map_sha256: str, **more) -> dict[str, str]:
    """A results table's Parquet schema metadata (str → str, as pyarrow stores it): the
    :func:`provenance`, the seed, every parameter (``parameters``: RunSpec as JSON) and ``more``
    (strings as they are, anything else as JSON). ``pyarrow.parquet.read_schema(path).metadata``
    reads it back (bytes keys and values)."""
    meta = {**provenance(spec, map_name, map_sha256), "seed": spec.seed, "parameters": spec.as_dict(), **more}
    return {k: v if isinstance(v, str) else json.dumps(v) for k, v in meta.items()}
