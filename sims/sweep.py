"""Monte Carlo sweeps over the velocity ratio Vp/Ve (``pe-jax sweep``).

For every ratio r of the sweep the pursuer speed is vp = r·ve; the map tensors for (vp, ve) come from
:func:`pe_jax.simulate.cached_tensors` (one build per ratio, shared by every policy pair), then every
(evader, pursuer) pair is simulated with :func:`pe_jax.simulate.run` (whole, or chunk by chunk) and
summarised with :func:`pe_jax.simulate.summarise`. Every point uses the same seed, so a point's numbers never depend on
which other points are in the sweep (with random starts the start states are the same at every ratio:
common random numbers, which also makes neighbouring ratios directly comparable).

What a sweep writes in its directory DIR:

- ``summary.csv``: tidy, one row per ratio × pair (:data:`SUMMARY_COLUMNS`);
- ``runs/ratio=<r>/<evader>-vs-<pursuer>.parquet``: the per-trajectory table of every point;
- ``manifest.json``: the sweep's parameters (map name and SHA-256, n, steps, dt, seed, ve, starts or
  scenario, geodesic mode, headings, versions), the requested ratios and pairs, and every finished
  point with its summary row and wall time. It is rewritten after each point, so an interrupted sweep
  resumes where it stopped;
- ``escape_probability.png`` and ``survival.png`` (see :func:`plot_escape_probability`,
  :func:`plot_survival`).

Where it runs (:mod:`sims.executors`): in this process (``executor="local"``, the default) or as
tasks of (ratio, pair, trajectory chunk) on a Dask cluster (``executor="dask"``); the tables are the
same bit for bit, and the executor is recorded in the manifest's invocations, not in the parameters,
so a sweep started on one resumes on the other.

Resuming: a rerun with the same parameters skips the finished points (their rows are read back from the
manifest, bit for bit). Adding ratios or pairs keeps the finished points; any other change refuses to
run without ``force`` and, with it, starts over. ``summary.csv``, the plots and the returned rows cover
the requested points only; finished points outside the request stay in the manifest (and on disk), so
asking for them again costs nothing.

This module imports neither JAX nor matplotlib at import time (the command line imports
:func:`add_parser` to build its help).
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import sys
import time
from collections.abc import Iterable, Sequence
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from precompute.errors import PeJaxError

MANIFEST_FORMAT = 1
MAX_POINTS = 10_000  # ratios in one --ratios range; more is almost certainly a typo in STEP

#: Columns of ``summary.csv``, in order. Escape-time quantiles are over the trajectories that escaped
#: (conditional on escape, in time units: steps·dt); ``km_median_escape_time`` is the unconditional
#: Kaplan–Meier median (empty when fewer than half escape within the horizon T·dt).
SUMMARY_COLUMNS = (
    "map", "ratio", "vp", "ve", "evader", "pursuer", "n", "escaped", "escape_prob", "ci_low", "ci_high",
    "median_escape_time", "q10_escape_time", "q25_escape_time", "q75_escape_time", "q90_escape_time",
    "km_median_escape_time", "s_empty_rate", "los_lost", "seed", "steps", "dt", "horizon",
)

#: Parameters that identify a sweep: a finished point is reused only if all of them match.
PARAM_KEYS = ("map", "map_sha256", "n", "steps", "dt", "seed", "ve", "scenario", "starts", "geodesic",
              "n_headings", "evader_headings", "turn_sigma", "waypoints", "method", "x64", "backend",
              "pe_jax_version", "jax_version")

_OUTPUTS = ("summary.csv", "escape_probability.png", "survival.png", "manifest.json")


# ----------------------------------------------------------------------------------------------
# ratios and pairs


def _ratio_error(text: str, why: str) -> PeJaxError:
    return PeJaxError(f"--ratios '{text}': {why} (give START:STOP:STEP, e.g. 1.0:2.0:0.05, or a comma list, "
                      "e.g. 1,1.5,2.5)")


def _number(text: str, item: str) -> float:
    try:
        x = float(item)
    except ValueError:
        raise _ratio_error(text, f"'{item.strip()}' is not a number") from None
    if not math.isfinite(x):
        raise _ratio_error(text, f"'{item.strip()}' is not a finite number")
    return x


def parse_ratios(text: str) -> list[float]:
    """``START:STOP:STEP`` (STOP included within rounding) or a comma list → sorted Vp/Ve ratios.

    Values are rounded to 10 decimals, so ``1:2:0.1`` gives 1.1, not 1.1000000000000001."""
    s = text.strip()
    if not s:
        raise _ratio_error(text, "empty")
    if ":" in s:
        if "," in s:
            raise _ratio_error(text, "mixes a range and a list")
        parts = s.split(":")
        if len(parts) != 3:
            raise _ratio_error(text, f"a range has three parts START:STOP:STEP, got {len(parts)}")
        start, stop, step = (_number(text, p) for p in parts)
        if step <= 0:
            raise _ratio_error(text, f"STEP must be positive, got {step:g}")
        if stop < start:
            raise _ratio_error(text, f"STOP {stop:g} is below START {start:g}")
        count = math.floor((stop - start) / step + 1e-9) + 1
        if count > MAX_POINTS:
            raise _ratio_error(text, f"{count} ratios (at most {MAX_POINTS}); is STEP right?")
        values = [start + i * step for i in range(count)]
    else:
        items = s.split(",")
        if any(not item.strip() for item in items):
            raise _ratio_error(text, "an empty item in the list")
        values = [_number(text, item) for item in items]
    return normalise_ratios(values, text)


def normalise_ratios(values: Iterable[float], text: str | None = None) -> list[float]:
    """Round to 10 decimals, check each is positive and finite and none repeats, sort."""
    values = list(values)
    label = text if text is not None else ",".join(str(v) for v in values)
    out = []
    for v in values:
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise _ratio_error(label, f"{v!r} is not a number") from None
        if not math.isfinite(x) or x <= 0:
            raise _ratio_error(label, f"every ratio must be a positive finite number, got {x:g}")
        out.append(round(x, 10))
    if not out:
        raise _ratio_error(label, "no ratios")
    seen: set[float] = set()
    for x in out:
        if x in seen:
            raise _ratio_error(label, f"{x!r} appears twice")
        seen.add(x)
    return sorted(out)


def ratio_key(r: float) -> str:
    """The ratio as it names points and folders: the shortest repr of the rounded float ('1.05')."""
    return repr(round(float(r), 10))


def _check_pairs(pairs: Sequence) -> list[tuple[str, str]]:
    from pe_jax.kernel_names import EVADERS, PURSUERS

    out: list[tuple[str, str]] = []
    for p in pairs:
        if isinstance(p, str) or len(p) != 2:
            raise PeJaxError(f"a policy pair is (evader, pursuer), got {p!r}")
        e, q = str(p[0]), str(p[1])
        if e not in EVADERS:
            raise PeJaxError(f"unknown evader '{e}' (known: {', '.join(EVADERS)})")
        if q not in PURSUERS:
            raise PeJaxError(f"unknown pursuer '{q}' (known: {', '.join(PURSUERS)})")
        if (e, q) not in out:
            out.append((e, q))
    if not out:
        raise PeJaxError("a sweep needs at least one (evader, pursuer) pair")
    return out


def point_key(r: float, evader: str, pursuer: str) -> str:
    return f"{ratio_key(r)}|{evader}|{pursuer}"


def table_path(r: float, evader: str, pursuer: str) -> str:
    """Per-trajectory table of a point, relative to the sweep directory."""
    return f"runs/ratio={ratio_key(r)}/{evader}-vs-{pursuer}.parquet"


# ----------------------------------------------------------------------------------------------
# Kaplan–Meier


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


# ----------------------------------------------------------------------------------------------
# the sweep


def _load_geometry(map_ref, progress_cb=None):
    """A MapGeometry from a path or bundled-map name, a MapSpec or a MapGeometry."""
    from precompute.build import MapGeometry, build_geometry
    from precompute.mapio import MapSpec
    from sims.maps import resolve_map

    if isinstance(map_ref, MapGeometry):
        return map_ref
    spec = map_ref if isinstance(map_ref, MapSpec) else resolve_map(str(map_ref))
    for w in spec.warnings:
        print(f"pe-jax: warning: {w}", file=sys.stderr)
    return build_geometry(spec, on_stage=progress_cb)


def _write_json(path: Path, obj) -> None:
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, indent=1, allow_nan=False) + "\n")
    os.replace(tmp, path)


def _write_parquet(path: Path, results: dict) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    cols = {"trajectory": np.arange(len(results["escaped"])), **{k: np.asarray(v) for k, v in results.items()}}
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    pq.write_table(pa.table(cols), tmp)
    os.replace(tmp, path)


def _read_results(path: Path) -> dict:
    import pyarrow.parquet as pq

    tab = pq.read_table(path, columns=["escaped", "escape_step"])
    return {c: tab.column(c).to_numpy() for c in ("escaped", "escape_step")}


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
        out += [f"{rel}: {c}" for c in ta.column_names
                if not np.array_equal(ta.column(c).to_numpy(), tb.column(c).to_numpy())]
    return out


def write_summary_csv(path: Path, rows: list[dict]) -> None:
    """Tidy CSV of ``rows`` with :data:`SUMMARY_COLUMNS` (None → empty cell; floats as shortest repr)."""
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    with tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(SUMMARY_COLUMNS)
        for r in rows:
            w.writerow(["" if r.get(c) is None else r[c] for c in SUMMARY_COLUMNS])
    os.replace(tmp, path)


def _row(geom, r: float, ve: float, evader: str, pursuer: str, results: dict, spec, summary: dict) -> dict:
    q = summary["time_to_escape"]
    t, ev = escape_times(results, spec.dt, spec.steps)
    kt, ks, _ = kaplan_meier(t, ev)

    def f(x):
        return None if x is None else float(x)

    def ft(x):  # times are steps·dt: drop the float noise of the product (2.7750000000000004 → 2.775)
        return None if x is None else round(float(x), 10)

    return {
        "map": geom.spec.name, "ratio": float(r), "vp": float(spec.vp), "ve": float(ve), "evader": evader,
        "pursuer": pursuer, "n": int(summary["n"]), "escaped": int(summary["escaped"]),
        "escape_prob": f(summary["escape_prob"]), "ci_low": f(summary["ci_low"]), "ci_high": f(summary["ci_high"]),
        "median_escape_time": ft(q["q50"]), "q10_escape_time": ft(q["q10"]), "q25_escape_time": ft(q["q25"]),
        "q75_escape_time": ft(q["q75"]), "q90_escape_time": ft(q["q90"]),
        "km_median_escape_time": ft(km_quantile(kt, ks, 0.5)), "s_empty_rate": f(summary["s_empty_rate"]),
        "los_lost": int(summary["los_lost"]), "seed": int(spec.seed), "steps": int(spec.steps),
        "dt": float(spec.dt), "horizon": float(spec.steps * spec.dt),
    }


def _param_diff(old: dict, new: dict) -> list[str]:
    return [f"{k}: {old.get(k)!r} → {new.get(k)!r}" for k in PARAM_KEYS if old.get(k) != new.get(k)]


def _start_over(out: Path) -> None:
    """Remove what a sweep writes in ``out`` (and nothing else)."""
    shutil.rmtree(out / "runs", ignore_errors=True)
    for name in _OUTPUTS:
        (out / name).unlink(missing_ok=True)


def _open_manifest(out: Path, params: dict, force: bool) -> dict:
    """The manifest to continue from: the existing one if its parameters match, else a fresh one
    (after removing the old outputs, which needs ``force``)."""
    fresh = {"format": MANIFEST_FORMAT, "params": params, "ratios": [], "pairs": [], "points": {},
             "tensors": {}, "critical_ratio": None, "invocations": []}
    if out.exists() and not out.is_dir():
        raise PeJaxError(f"{out} exists and is not a directory")
    mpath = out / "manifest.json"
    if not mpath.exists():
        stale = [n for n in _OUTPUTS if (out / n).exists()] + (["runs/"] if (out / "runs").exists() else [])
        if stale and not force:
            raise PeJaxError(f"{out} holds sweep outputs ({', '.join(stale)}) but no manifest.json; "
                             "pass --force to start over")
        if stale:
            _start_over(out)
        return fresh
    try:
        old = json.loads(mpath.read_text())
        if old.get("format") != MANIFEST_FORMAT or not isinstance(old.get("points"), dict):
            raise ValueError("unknown manifest format")
    except (ValueError, OSError) as e:
        if not force:
            raise PeJaxError(f"{mpath} is unreadable ({e}); pass --force to start the sweep over") from None
        _start_over(out)
        return fresh
    diff = _param_diff(old.get("params", {}), params)
    if diff:
        if not force:
            raise PeJaxError(f"{out} holds a sweep with other parameters ({'; '.join(diff)}); its finished "
                             "points do not apply. Pass --force to start over, or choose another -o DIR")
        _start_over(out)
        return fresh
    old.setdefault("tensors", {})
    old.setdefault("invocations", [])
    return old


def run_sweep(map_ref, ratios, pairs, n: int, steps: int, out_dir, *, dt: float = 0.05, ve: float | None = None,
              seed: int = 0, scenario: str | None = None, starts: str = "random", geodesic: str = "field",
              n_headings: int = 32, evader_headings: int = 16, turn_sigma: float = 0.3, waypoints=(),
              force: bool = False, progress: bool = True, plots: bool = True, executor="local",
              scheduler: str | None = None, workers: int | None = None, chunk: int | None = None) -> list[dict]:
    """Sweep Vp/Ve over ``ratios`` for every (evader, pursuer) in ``pairs``; write DIR as the module
    docstring says and return the summary rows (ratio-major, pairs in the given order).

    ``map_ref``: a map file, a bundled map's name, a MapSpec or a MapGeometry. ``ratios``: a sequence
    of numbers or a ``--ratios`` string. ``ve``: the evader speed (None: the scenario's, else 1);
    vp = ratio·ve. ``scenario``: start every trajectory at that scenario's positions; otherwise
    ``starts`` is "random" (surveillance holds at t = 0) or "eq31" (and eq. 3.1: no immediate escape).
    ``executor``: "local" (this process), "dask" (a Dask cluster: the one at ``scheduler``, else a
    LocalCluster of ``workers`` processes started and closed here) or an executor object
    (:mod:`sims.executors`). ``chunk``: trajectories per task and per kernel batch (default
    :data:`sims.executors.DEFAULT_CHUNK`); neither changes the numbers, so a sweep may be resumed on
    another executor. Raises PeJaxError on bad input and on a directory holding a sweep with other
    parameters (unless ``force``, which starts that sweep over)."""
    import jax

    import pe_jax
    from pe_jax import simulate as S
    from pe_jax.kernel_names import GEODESIC_MODES
    from sims import executors as X

    t_begin = time.perf_counter()
    ratios = parse_ratios(ratios) if isinstance(ratios, str) else normalise_ratios(ratios)
    pairs = _check_pairs(pairs)
    if geodesic not in GEODESIC_MODES:
        raise PeJaxError(f"unknown geodesic mode '{geodesic}' (known: {', '.join(GEODESIC_MODES)})")
    if scenario is None and starts not in ("random", "eq31"):
        raise PeJaxError(f"unknown start option '{starts}' (known: random, eq31)")
    if int(n) != n or int(steps) != steps:
        raise PeJaxError(f"-n and --steps must be whole numbers (got {n}, {steps})")
    n, steps, seed = int(n), int(steps), int(seed)
    waypoints = tuple((float(x), float(y)) for x, y in waypoints)
    out = Path(out_dir)
    chunk = X.DEFAULT_CHUNK if chunk is None else chunk
    if int(chunk) != chunk or chunk < 1:
        raise PeJaxError(f"--chunk must be a whole number of at least 1, got {chunk}")
    chunk = int(chunk)
    ex = X.make_executor(executor, scheduler, workers)

    display = _Display(progress, len(ratios) * len(pairs))
    with display:
        display.status("geometry")
        geom = _load_geometry(map_ref, lambda stage: display.status(f"geometry: {stage}"))
        if scenario is not None:
            sc = geom.spec.scenario(scenario)
            ve = sc.ve if ve is None else ve
        ve = 1.0 if ve is None else float(ve)
        if not (ve > 0 and math.isfinite(ve)):
            raise PeJaxError(f"--ve must be a positive number, got {ve}")

        job = X.SweepJob(
            map_ref=X.map_reference(map_ref, geom) if ex.kind == "dask" else geom.spec.source,
            map_name=geom.spec.name, map_sha256=geom.spec.sha256, n=n, steps=steps, dt=float(dt), seed=seed, ve=ve,
            scenario=scenario, starts="random" if scenario is not None else starts, geodesic=geodesic,
            n_headings=int(n_headings), evader_headings=int(evader_headings), turn_sigma=float(turn_sigma),
            waypoints=waypoints, chunk=chunk, x64=bool(jax.config.jax_enable_x64), pe_jax_version=pe_jax.__version__,
            jax_version=jax.__version__, source=X.source_fingerprint())

        for e, p in pairs:  # every argument checked before anything is written, built or started
            job.spec(ratios[0], e, p).validate()
        for w in waypoints:
            geom.spec.require_inside(np.asarray(w), "waypoint")

        if ex.kind != "local":
            display.status(f"starting the {ex.kind} executor")
        with ex:
            env = ex.environment()  # where the tasks run: its backend goes into the parameters
            bad = X.version_mismatches(job, env)
            if bad:
                raise PeJaxError(f"the {ex.kind} executor's workers have {', '.join(bad)}; they need the same "
                                 "pe-jax source (source: a hash of pe_jax/ and precompute/, read when a process "
                                 "first needs it) and version, JAX version and JAX_ENABLE_X64 as this process "
                                 "(docs/cluster.md)")
            params = {
                "map": geom.spec.name, "map_sha256": geom.spec.sha256, "n": n, "steps": steps, "dt": float(dt),
                "seed": seed, "ve": ve, "scenario": scenario, "starts": None if scenario is not None else starts,
                "geodesic": geodesic, "n_headings": int(n_headings), "evader_headings": int(evader_headings),
                "turn_sigma": float(turn_sigma), "waypoints": [list(w) for w in waypoints], "method": "fixedpoint",
                "x64": job.x64, "backend": env["backend"], "pe_jax_version": pe_jax.__version__,
                "jax_version": jax.__version__,
            }
            manifest = _open_manifest(out, params, force)
            out.mkdir(parents=True, exist_ok=True)
            manifest["ratios"] = [ratio_key(r) for r in ratios]
            manifest["pairs"] = [list(pr) for pr in pairs]
            mpath = out / "manifest.json"

            if manifest.get("critical_ratio") is None:
                display.status("critical ratio (environment only)")
                from precompute.omega import DIR_NAMES, critical_ratio

                t0 = time.perf_counter()
                c = critical_ratio(geom)
                manifest["critical_ratio"] = {
                    "ratio": c.ratio, "below": c.below, "resolution": c.resolution, "evaluations": c.evaluations,
                    "collapsing_below": [[int(v), DIR_NAMES[d]] for v, d in c.collapsing],
                    "seconds": time.perf_counter() - t0}

            def finished(key: str) -> bool:
                pt = manifest["points"].get(key)
                return pt is not None and (out / pt["table"]).exists()

            todo = [(r, e, p) for r in ratios for e, p in pairs if not finished(point_key(r, e, p))]
            skipped = len(ratios) * len(pairs) - len(todo)
            display.start(skipped)
            computed_results: dict[str, dict] = {}
            t_points = time.perf_counter()
            for ev in ex.execute(geom, job, todo, status=display.status, on_chunk=display.chunks):
                r = ev.ratio
                if isinstance(ev, X.TensorsReady):
                    manifest["tensors"][ratio_key(r)] = {"seconds": ev.seconds, "empty_borders": ev.empty_borders,
                                                         "spacing": ev.spacing}
                    continue
                e, p, results = ev.evader, ev.pursuer, ev.results
                spec = job.spec(r, e, p)
                t0 = time.perf_counter()
                summary = S.summarise(results, spec)
                wall = ev.seconds + time.perf_counter() - t0
                row = _row(geom, r, ve, e, p, results, spec, summary)
                key = point_key(r, e, p)
                rel = table_path(r, e, p)
                _write_parquet(out / rel, results)
                computed_results[key] = results
                manifest["points"][key] = {
                    "ratio": float(r), "evader": e, "pursuer": p, "table": rel, "wall_s": wall,
                    "finished_at": datetime.now(timezone.utc).isoformat(timespec="seconds"), "row": row}
                _write_json(mpath, manifest)  # after every point: an interrupted sweep resumes here
                display.advance()
            points_s = time.perf_counter() - t_points
            executor_info = {**ex.describe(), "chunk": chunk}

        rows = [manifest["points"][point_key(r, e, p)]["row"] for r in ratios for e, p in pairs]
        write_summary_csv(out / "summary.csv", rows)
        t_plot = time.perf_counter()
        if plots:
            display.status("plots")
            crit = manifest["critical_ratio"]
            plot_escape_probability(rows, out / "escape_probability.png", critical=crit)
            chosen = spread(ratios, 4)
            curves = {}
            for e, p in pairs:
                for r in chosen:
                    key = point_key(r, e, p)
                    res = computed_results.get(key) or _read_results(out / manifest["points"][key]["table"])
                    curves.setdefault((e, p), []).append((r, *escape_times(res, float(dt), steps)))
            plot_survival(curves, out / "survival.png", map_name=geom.spec.name, n=n, horizon=steps * float(dt))
        manifest["invocations"].append({
            "at": datetime.now(timezone.utc).isoformat(timespec="seconds"), "computed": len(todo),
            "skipped": skipped, "executor": executor_info, "points_s": points_s,
            "plots_s": time.perf_counter() - t_plot,
            "wall_s": time.perf_counter() - t_begin})
        manifest["wall_s_last"] = time.perf_counter() - t_begin
        _write_json(mpath, manifest)
    return rows


def spread(values: Sequence[float], k: int) -> list[float]:
    """Up to k values spread evenly over ``values`` (first and last included)."""
    if len(values) <= k:
        return list(values)
    idx = sorted({int(round(i)) for i in np.linspace(0, len(values) - 1, k)})
    return [values[i] for i in idx]


class _Display:
    """The rich progress display of a sweep: points done / total, the current ratio, pair and stage.
    Off when ``enabled`` is false or stdout or stderr is not a terminal (pipes, logs, CI, tests)."""

    def __init__(self, enabled: bool, total: int):
        from rich.console import Console

        console = Console(stderr=True, highlight=False)
        self.on = bool(enabled) and console.is_terminal and sys.stdout.isatty()
        self.total = total
        self.progress = None
        if self.on:
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                                       TimeRemainingColumn)

            self.progress = Progress(TextColumn("[bold]sweep"), BarColumn(), MofNCompleteColumn(),
                                     TextColumn("points"), TimeElapsedColumn(), TextColumn("eta"),
                                     TimeRemainingColumn(), TextColumn("{task.fields[chunks]}"),
                                     TextColumn("{task.description}"), console=console, transient=True)
            self.task = self.progress.add_task("", total=total, start=False, chunks="")

    def __enter__(self):
        if self.progress:
            self.progress.__enter__()
        return self

    def __exit__(self, *exc):
        if self.progress:
            self.progress.__exit__(*exc)

    def start(self, done: int) -> None:
        if self.progress:
            self.progress.start_task(self.task)
            self.progress.update(self.task, completed=done)

    def status(self, text: str, advance: int = 0) -> None:
        if self.progress:
            self.progress.update(self.task, description=text, advance=advance)

    def advance(self) -> None:
        if self.progress:
            self.progress.advance(self.task)

    def chunks(self, done: int, total: int) -> None:
        """Chunks of this invocation's points done (from the executor: Dask futures as they complete)."""
        if self.progress:
            self.progress.update(self.task, chunks=f"chunks {done}/{total}")


# ----------------------------------------------------------------------------------------------
# plots (matplotlib's object API only: Figure + FigureCanvasAgg, never pyplot)

DPI = 150
_PAIR_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf",
                 "#7f7f7f", "#bcbd22")
_PAIR_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*", "<", ">")
_RATIO_STYLES = ("-", "--", "-.", ":")


def _figure(w: float, h: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path: Path) -> None:
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    fig.savefig(tmp, dpi=DPI, format="png")
    os.replace(tmp, path)


def plot_escape_probability(rows: list[dict], out: Path, critical: dict | None = None) -> None:
    """Escape probability against Vp/Ve, one line per (evader, pursuer) pair with its Wilson 95 %
    interval as a band; the environment-only critical ratio as a dashed vertical line."""
    fig = _figure(7.5, 4.8)
    ax = fig.add_subplot()
    pairs = list(dict.fromkeys((r["evader"], r["pursuer"]) for r in rows))
    for i, (e, p) in enumerate(pairs):
        mine = sorted((r for r in rows if (r["evader"], r["pursuer"]) == (e, p)), key=lambda r: r["ratio"])
        x = np.array([r["ratio"] for r in mine])
        y = np.array([r["escape_prob"] for r in mine])
        lo = np.array([r["ci_low"] for r in mine])
        hi = np.array([r["ci_high"] for r in mine])
        c = _PAIR_COLOURS[i % len(_PAIR_COLOURS)]
        ax.fill_between(x, lo, hi, color=c, alpha=0.18, linewidth=0, step=None)
        if len(x) == 1:  # a band needs two ratios: show the interval as an error bar
            ax.errorbar(x, y, yerr=[y - lo, hi - y], color=c, capsize=4, linewidth=1)
        ax.plot(x, y, color=c, marker=_PAIR_MARKERS[i % len(_PAIR_MARKERS)], markersize=4, linewidth=1.6,
                label=f"{e} vs {p}")
    xs = [r["ratio"] for r in rows]
    note = None
    if critical is not None:
        cr = critical.get("ratio")
        if cr is not None and cr > 0:
            ax.axvline(cr, color="black", linestyle="--", linewidth=1.2,
                       label=f"critical Vp/Ve = {cr:.3g} (environment only: some Ω-border empty below)")
        elif cr == 0:
            note = "no Ω-border empties at any Vp/Ve (no environment-only critical ratio)"
        else:
            note = f"some Ω-border is empty even at Vp/Ve = {critical.get('below'):g}"
    if note:
        ax.text(0.01, 0.02, note, transform=ax.transAxes, fontsize=8, color="0.3")
    span = max(xs) - min(xs)
    pad = 0.04 * span if span > 0 else 0.1 * max(xs)
    lo_x = min(xs) - pad
    if critical is not None and critical.get("ratio"):
        lo_x = min(lo_x, critical["ratio"] - pad)
    ax.set_xlim(lo_x, max(xs) + pad)
    top = max(r["ci_high"] for r in rows)
    ax.set_ylim(-0.01 if top < 0.6 else -0.02, 1.02 if top >= 0.6 else min(1.02, 1.2 * top + 0.02))
    ax.set_xlabel("speed ratio Vp/Ve (pursuer speed / evader speed, dimensionless)")
    r0 = rows[0]
    ax.set_ylabel(f"escape probability by t = {r0['horizon']:g}  (fraction of N)")
    ax.set_title(f"{r0['map']}: escape probability vs Vp/Ve  (N = {r0['n']} per point, T = {r0['steps']} steps "
                 f"× dt {r0['dt']:g}, seed {r0['seed']})", fontsize=10)
    ax.grid(True, color="0.9", linewidth=0.6)
    ax.legend(fontsize=8, loc="best", title="evader vs pursuer (band: Wilson 95 % interval)", title_fontsize=8)
    _save(fig, out)


def plot_survival(curves: dict, out: Path, *, map_name: str, n: int, horizon: float) -> None:
    """Kaplan–Meier survival of the time to escape, censored at the horizon T·dt: one panel per
    (evader, pursuer) pair, one line per ratio (``curves[(e, p)] = [(ratio, times, escaped), ...]``)."""
    pairs = list(curves)
    cols = min(len(pairs), 3)
    rows_ = math.ceil(len(pairs) / cols)
    fig = _figure(4.2 * cols + 0.6, 3.4 * rows_ + 0.6)
    axes = fig.subplots(rows_, cols, squeeze=False, sharex=True, sharey=True)
    ratios = sorted({r for lst in curves.values() for r, _, _ in lst})
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    colour = {r: cmap(0.85 * i / max(len(ratios) - 1, 1)) for i, r in enumerate(ratios)}
    km = {pr: [(r, ev, *kaplan_meier(t, ev)[:2]) for r, t, ev in sorted(curves[pr], key=lambda c: c[0])]
          for pr in pairs}
    low = min(float(ks.min()) for lst in km.values() for _, _, _, ks in lst)
    bottom = 0.0 if low < 0.5 else math.floor((low - 0.05) * 10) / 10  # room for the curves, 0 when it matters
    for k, (e, p) in enumerate(pairs):
        ax = axes[k // cols][k % cols]
        for r, ev, kt, ks in km[(e, p)]:
            x = np.concatenate([kt, [horizon]])
            y = np.concatenate([ks, [ks[-1]]])
            ax.step(x, y, where="post", color=colour[r], linestyle=_RATIO_STYLES[ratios.index(r) % 4],
                    linewidth=1.6, label=f"Vp/Ve = {ratio_key(r)}  ({int(ev.sum())}/{len(ev)} escaped)")
        ax.set_title(f"{e} vs {p}", fontsize=10)
        ax.set_xlim(0, horizon)
        ax.set_ylim(bottom - 0.02 * (1 - bottom), 1 + 0.02 * (1 - bottom))
        ax.grid(True, color="0.9", linewidth=0.6)
        ax.legend(fontsize=7, loc="lower left")
        if k // cols == rows_ - 1 or k + cols >= len(pairs):
            ax.set_xlabel("time t since start (time units: steps × dt)")
            ax.tick_params(labelbottom=True)
        if k % cols == 0:
            ax.set_ylabel("P(no escape by t)  (Kaplan–Meier)")
    for k in range(len(pairs), rows_ * cols):
        axes[k // cols][k % cols].set_visible(False)
    axis = "" if bottom == 0 else f"; y axis from {bottom:g}"
    fig.suptitle(f"{map_name}: Kaplan–Meier survival of the time to escape (N = {n} per curve, censored at "
                 f"T·dt = {horizon:g}{axis})", fontsize=11)
    _save(fig, out)


# ----------------------------------------------------------------------------------------------
# command line


def add_parser(sub, map_help: str):
    """Register ``pe-jax sweep`` on an argparse subparsers object (``func=cmd_sweep``)."""
    from pe_jax.kernel_names import EVADERS, GEODESIC_MODES, PURSUERS

    p = sub.add_parser(
        "sweep", help="Monte Carlo sweep over Vp/Ve for policy pairs: summary.csv, per-trajectory tables, "
                      "plots; resumable",
        description="For each ratio r (vp = r·ve) and each evader × pursuer pair, simulate N trajectories with "
                    "the same seed. DIR gets summary.csv, runs/ratio=<r>/<evader>-vs-<pursuer>.parquet, "
                    "manifest.json, escape_probability.png and survival.png. Rerunning into the same DIR skips "
                    "finished points; adding ratios or pairs keeps them; other changes need --force.")
    p.add_argument("map", metavar="MAP", help=map_help)
    st = p.add_mutually_exclusive_group()
    st.add_argument("--scenario", default=None, metavar="NAME", help="start every trajectory at this scenario's "
                    "positions (its ve is the default --ve)")
    st.add_argument("--random-starts", dest="starts", action="store_const", const="random",
                    help="starts uniform in W with surveillance holding at t = 0 (the default)")
    st.add_argument("--starts", dest="starts", choices=["random", "eq31"],
                    help="random, or eq31: also with eq. 3.1's condition that the evader cannot escape at once")
    p.add_argument("--ratios", required=True, metavar="START:STOP:STEP|R1,R2,...",
                   help="Vp/Ve values: a range with STOP included (e.g. 1.0:2.0:0.05) or a comma list")
    p.add_argument("--ve", type=float, default=None, help="evader speed (default: the scenario's, else 1); "
                   "vp = ratio·ve")
    p.add_argument("--evader", action="append", choices=EVADERS, default=None, metavar="E",
                   help=f"evader policy, repeatable ({', '.join(EVADERS)}; default random_walk)")
    p.add_argument("--pursuer", action="append", choices=PURSUERS, default=None, metavar="P",
                   help=f"pursuer policy, repeatable; every evader meets every pursuer ({', '.join(PURSUERS)}; "
                        "default s_set)")
    p.add_argument("-n", type=int, default=1024, help="trajectories per point (default 1024)")
    p.add_argument("--steps", type=int, default=500, help="time steps T per trajectory (default 500)")
    p.add_argument("--dt", type=float, default=0.05, help="time step (default 0.05)")
    p.add_argument("--seed", type=int, default=0, help="seed, the same for every point (default 0)")
    p.add_argument("--geodesic", choices=GEODESIC_MODES, default="field",
                   help="field: S-set geodesics from the distance field (default); exact: visibility per edge")
    p.add_argument("--headings", type=int, default=32, help="pursuer candidate headings K (default 32)")
    p.add_argument("--evader-headings", type=int, default=16, help="adversary headings H (default 16)")
    p.add_argument("--turn-sigma", type=float, default=0.3, help="random-walk heading noise per step (rad)")
    p.add_argument("--waypoints", default=None, metavar="'X,Y X,Y ...'", help="the waypoints evader's route")
    p.add_argument("-o", "--output", required=True, metavar="DIR")
    p.add_argument("--force", action="store_true",
                   help="if DIR holds a sweep with other parameters, delete its outputs and start over")
    ex = p.add_argument_group("where it runs (the numbers are the same on every executor, docs/cluster.md)")
    ex.add_argument("--executor", choices=["local", "dask"], default="local",
                    help="local: in this process (default); dask: tasks of (ratio, pair, trajectory chunk) on a "
                         "Dask cluster")
    where = ex.add_mutually_exclusive_group()
    where.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="with --executor dask: the scheduler of a running cluster, e.g. tcp://host:8786")
    where.add_argument("--workers", type=int, default=None, metavar="N",
                       help="with --executor dask and no --scheduler: start a local cluster of N worker processes "
                            "(default: one per CPU core)")
    ex.add_argument("--chunk", type=int, default=None, metavar="C",
                    help="trajectories per task and kernel batch (default 4096)")
    p.set_defaults(func=cmd_sweep)
    return p


def cmd_sweep(args) -> int:
    from pe_jax.simulate import parse_waypoints

    ratios = parse_ratios(args.ratios)  # before anything slow: a typo fails at once
    evaders = list(dict.fromkeys(args.evader or ["random_walk"]))
    pursuers = list(dict.fromkeys(args.pursuer or ["s_set"]))
    pairs = [(e, p) for e in evaders for p in pursuers]
    t0 = time.perf_counter()
    rows = run_sweep(args.map, ratios, pairs, args.n, args.steps, args.output, dt=args.dt, ve=args.ve,
                     seed=args.seed, scenario=args.scenario, starts=args.starts or "random",
                     geodesic=args.geodesic, n_headings=args.headings, evader_headings=args.evader_headings,
                     turn_sigma=args.turn_sigma, waypoints=parse_waypoints(args.waypoints), force=args.force,
                     progress=True, executor=args.executor, scheduler=args.scheduler, workers=args.workers,
                     chunk=args.chunk)
    wall = time.perf_counter() - t0
    out = Path(args.output)
    manifest = json.loads((out / "manifest.json").read_text())
    last = manifest["invocations"][-1]
    from rich.console import Console
    from rich.table import Table

    console = Console(highlight=False)
    tab = Table("Vp/Ve", "evader", "pursuer", "P(escape)", "95 % CI", "median t", "S-empty", box=None)
    for r in rows:
        med = "" if r["median_escape_time"] is None else f"{r['median_escape_time']:.3g}"
        tab.add_row(ratio_key(r["ratio"]), r["evader"], r["pursuer"], f"{r['escape_prob']:.3f}",
                    f"[{r['ci_low']:.3f}, {r['ci_high']:.3f}]", med, f"{r['s_empty_rate']:.3g}")
    console.print(tab)
    cr = manifest["critical_ratio"]["ratio"]
    on = last["executor"]
    where = "" if on["kind"] == "local" else f" on {on['workers']} Dask workers"
    console.print(f"{rows[0]['map']}: {len(rows)} points ({last['computed']} computed{where}, "
                  f"{last['skipped']} reused) "
                  f"in {wall:.1f} s; critical Vp/Ve (environment only) {cr if cr is not None else 'none'}; "
                  f"wrote {out / 'summary.csv'}, {out / 'runs'}/, {out / 'manifest.json'}, "
                  f"{out / 'escape_probability.png'}, {out / 'survival.png'}")
    return 0
