"""The sweep itself (:func:`run_sweep`): check the request, open the manifest (resume or start over),
hand the unfinished points to an executor, record each point as it arrives (its table, its summary
row, the manifest), then write ``summary.csv`` and the plots; and its live display (:class:`Display`:
a bar on a terminal, one line per point in a log).

JAX is imported when a sweep runs (for its version and float width), not with this module: the
command line builds its parser without it.
"""

from __future__ import annotations

import math
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, ProgressColumn, TextColumn, TimeElapsedColumn
from rich.text import Text

import pe_jax
from pe_jax.spec import GEODESIC_MODES, START_MODES, RunSpec, default
from precompute.errors import PeJaxError
from precompute.omega import DIR_NAMES, critical_ratio
from sims.stats import escape_times, provenance, summarise, table_metadata
from sims.sweep import executors as X
from sims.sweep.manifest import open_manifest, sweep_params, write_json
from sims.sweep.plan import (check_pairs, load_geometry, normalise_ratios, parse_ratios, point_key, ratio_key,
                             table_path)
from sims.sweep.plots import plot_escape_probability, plot_escape_time, plot_survival, survival_ratios
from sims.sweep.tables import read_results, summary_row, write_parquet, write_summary_csv


def run_sweep(map_ref, ratios, pairs, n: int, steps: int, out_dir, *, dt: float = default("dt"),
              ve: float | None = None, seed: int = default("seed"), scenario: str | None = None,
              starts: str = default("starts"), geodesic: str = default("geodesic"), guard: str = default("guard"),
              n_headings: int = default("n_headings"), evader_headings: int = default("evader_headings"),
              turn_sigma: float = default("turn_sigma"), waypoints=default("waypoints"), force: bool = False,
              progress: bool = True, plots: bool = True, executor="local", scheduler: str | None = None,
              workers: int | None = None, chunk: int | None = None) -> list[dict]:
    """Sweep Vp/Ve over ``ratios`` for every (evader, pursuer) in ``pairs``; write DIR as the
    :mod:`sims.sweep` docstring says and return the summary rows (ratio-major, pairs in the given order).

    ``map_ref``: a map file, a bundled map's name, a MapSpec or a MapGeometry. ``ratios``: a sequence
    of numbers or a ``--ratios`` string. ``ve``: the evader speed (None: the scenario's, else 1);
    vp = ratio·ve. ``scenario``: start every trajectory at that scenario's positions; otherwise
    ``starts`` is "random" (surveillance holds at t = 0), "eq31" (and eq. 3.1: no immediate escape),
    "s_set" (P_0 ∈ S(E_0, P_0)) or "guarded" (also the guard). ``guard``: "eq31" judges every pair by
    the guarded S set (the s_set pursuer is then the guarded pursuer; docs/step.md).
    The other run settings are :class:`pe_jax.spec.RunSpec`'s (and default to its defaults).
    ``executor``: "local" (this process), "dask" (a Dask cluster: the one at ``scheduler``, else a
    LocalCluster of ``workers`` processes started and closed here) or an executor object
    (:mod:`sims.sweep.executors`). ``chunk``: trajectories per task and per kernel batch (default
    :data:`sims.sweep.executors.DEFAULT_CHUNK`); neither changes the numbers, so a sweep may be resumed
    on another executor. Raises PeJaxError on bad input and on a directory holding a sweep with other
    parameters (unless ``force``, which starts that sweep over)."""
    import jax

    t_begin = time.perf_counter()
    ratios = parse_ratios(ratios) if isinstance(ratios, str) else normalise_ratios(ratios)
    pairs = check_pairs(pairs)
    if geodesic not in GEODESIC_MODES:
        raise PeJaxError(f"unknown geodesic mode '{geodesic}' (known: {', '.join(GEODESIC_MODES)})")
    if scenario is None and starts not in START_MODES:
        raise PeJaxError(f"unknown start option '{starts}' (known: {', '.join(START_MODES)})")
    if int(n) != n or int(steps) != steps:
        raise PeJaxError(f"-n and --steps must be whole numbers (got {n}, {steps})")
    waypoints = tuple((float(x), float(y)) for x, y in waypoints)
    out = Path(out_dir)
    chunk = X.DEFAULT_CHUNK if chunk is None else chunk
    if int(chunk) != chunk or chunk < 1:
        raise PeJaxError(f"--chunk must be a whole number of at least 1, got {chunk}")
    chunk = int(chunk)
    ex = X.make_executor(executor, scheduler, workers)

    display = Display(progress, len(ratios) * len(pairs))
    with display:
        display.status("geometry")
        geom = load_geometry(map_ref, lambda stage: display.status(f"geometry: {stage}"))
        if scenario is not None:
            sc = geom.spec.scenario(scenario)
            ve = sc.ve if ve is None else ve
        ve = 1.0 if ve is None else float(ve)
        if not (ve > 0 and math.isfinite(ve)):
            raise PeJaxError(f"--ve must be a positive number, got {ve}")

        # the settings of every point (vp = ve and the default pair stand in for a point's own: job.spec)
        run = RunSpec(vp=ve, ve=ve, dt=float(dt), steps=int(steps), n=int(n), seed=int(seed),
                      n_headings=int(n_headings), turn_sigma=float(turn_sigma), scenario=scenario,
                      starts="random" if scenario is not None else starts, geodesic=geodesic, guard=guard,
                      evader_headings=int(evader_headings), waypoints=waypoints)
        job = X.SweepJob(
            map_ref=X.map_reference(map_ref, geom) if ex.kind == "dask" else geom.spec.source,
            map_name=geom.spec.name, map_sha256=geom.spec.sha256, run=run, chunk=chunk,
            x64=bool(jax.config.jax_enable_x64), pe_jax_version=pe_jax.__version__, jax_version=jax.__version__,
            source=X.source_fingerprint())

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
            params = sweep_params(run, map_name=geom.spec.name, map_sha256=geom.spec.sha256, x64=job.x64,
                                  backend=env["backend"], pe_jax_version=pe_jax.__version__,
                                  jax_version=jax.__version__, source=job.source)
            manifest = open_manifest(out, params, force)
            out.mkdir(parents=True, exist_ok=True)
            manifest["ratios"] = [ratio_key(r) for r in ratios]
            manifest["pairs"] = [list(pr) for pr in pairs]
            mpath = out / "manifest.json"

            if manifest.get("critical_ratio") is None:
                display.status("critical ratio (environment only)")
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
            display.start(skipped, len(todo))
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
                summary = summarise(results, spec)
                wall = ev.seconds + time.perf_counter() - t0
                row = summary_row(geom.spec.name, r, e, p, results, spec, summary, map_sha256=geom.spec.sha256)
                key = point_key(r, e, p)
                rel = table_path(r, e, p)
                write_parquet(out / rel, results, table_metadata(spec, geom.spec.name, geom.spec.sha256,
                                                                 jax_version=job.jax_version, ratio=float(r)))
                computed_results[key] = results
                manifest["points"][key] = {
                    "ratio": float(r), "evader": e, "pursuer": p, "table": rel, "wall_s": wall,
                    "finished_at": datetime.now(timezone.utc).isoformat(timespec="seconds"), "row": row}
                write_json(mpath, manifest)  # after every point: an interrupted sweep resumes here
                display.advance(row, wall)
            points_s = time.perf_counter() - t_points
            executor_info = {**ex.describe(), "chunk": chunk}

        # rows of manifests written before rows carried their provenance get it from the sweep's
        # parameters, which a resumed sweep shares (map SHA-256, version, starts, geodesic mode)
        known = provenance(run, geom.spec.name, geom.spec.sha256)
        rows = [{**known, **manifest["points"][point_key(r, e, p)]["row"]} for r in ratios for e, p in pairs]
        write_summary_csv(out / "summary.csv", rows)
        t_plot = time.perf_counter()
        if plots:
            display.status("plots")
            crit = manifest["critical_ratio"]
            plot_escape_probability(rows, out / "escape_probability.png", critical=crit)
            plot_escape_time(rows, out / "escape_time.png")
            chosen = survival_ratios(ratios)
            curves = {}
            for e, p in pairs:
                for r in chosen:
                    key = point_key(r, e, p)
                    res = computed_results.get(key) or read_results(out / manifest["points"][key]["table"])
                    curves.setdefault((e, p), []).append((r, *escape_times(res, run.dt, run.steps)))
            plot_survival(curves, out / "survival.png", map_name=geom.spec.name, n=run.n, horizon=run.steps * run.dt,
                          all_ratios=ratios)
        manifest["invocations"].append({
            "at": datetime.now(timezone.utc).isoformat(timespec="seconds"), "computed": len(todo),
            "skipped": skipped, "executor": executor_info, "points_s": points_s,
            "plots_s": time.perf_counter() - t_plot,
            "wall_s": time.perf_counter() - t_begin})
        manifest["wall_s_last"] = time.perf_counter() - t_begin
        write_json(mpath, manifest)
    return rows


class Display:
    """The live display of a sweep: points done / total, elapsed time, the ETA, the current ratio,
    pair and stage. A rich bar when ``enabled`` and stdout and stderr are terminals; in a log
    (enabled, but stderr or stdout not a terminal) one line per finished point on stderr; nothing
    when not ``enabled`` (tests, callers of their own).

    The ETA is this invocation's elapsed time per unit of work done times the work left, the work
    being its points, or its chunks where the executor reports them (finer: chunks of every point).
    rich's own estimate (TimeRemainingColumn) needs two updates within its last 30 s, so it stayed
    at -:--:-- while points take longer than that (and during the first point)."""

    def __init__(self, enabled: bool, total: int, stream=None):
        console = Console(stderr=True, highlight=False)
        self.bar = bool(enabled) and console.is_terminal and sys.stdout.isatty()
        self.lines = bool(enabled) and not self.bar
        self.stream = stream
        self.total = total
        self.progress = None
        self.skipped = 0
        self.todo = 0
        self.points = 0  # points computed by this invocation
        self.fraction = 0.0  # of this invocation's work done
        self.t0 = None
        if self.bar:
            self.progress = Progress(TextColumn("[bold]sweep"), BarColumn(), MofNCompleteColumn(),
                                     TextColumn("points"), TimeElapsedColumn(), TextColumn("eta"), _EtaColumn(self),
                                     TextColumn("{task.fields[chunks]}"), TextColumn("{task.description}"),
                                     console=console, transient=True)
            self.task = self.progress.add_task("", total=total, start=False, chunks="")

    def __enter__(self):
        if self.progress:
            self.progress.__enter__()
        return self

    def __exit__(self, *exc):
        if self.progress:
            self.progress.__exit__(*exc)

    def start(self, done: int, todo: int | None = None) -> None:
        """The points begin: ``done`` of them reused, ``todo`` to compute."""
        self.skipped, self.todo = done, self.total - done if todo is None else todo
        self.t0 = time.perf_counter()
        if self.progress:
            self.progress.start_task(self.task)
            self.progress.update(self.task, completed=done)

    def eta(self) -> float | None:
        """Seconds left (None before any work is done)."""
        if self.t0 is None or self.fraction <= 0:
            return None
        return (time.perf_counter() - self.t0) * (1 - self.fraction) / self.fraction

    def status(self, text: str, advance: int = 0) -> None:
        if self.progress:
            self.progress.update(self.task, description=text, advance=advance)

    def advance(self, row: dict | None = None, seconds: float | None = None) -> None:
        """One point finished (``row``: its summary row, for the log line; ``seconds``: its wall time)."""
        self.points += 1
        self.fraction = max(self.fraction, self.points / max(self.todo, 1))
        if self.progress:
            self.progress.advance(self.task)
        if self.lines:
            what = ""
            if row is not None:
                what = (f" Vp/Ve = {ratio_key(row['ratio'])} {row['evader']} vs {row['pursuer']}: P(escape) "
                        f"{row['escape_prob']:.4f} [{row['ci_low']:.4f}, {row['ci_high']:.4f}]")
            took = "" if seconds is None else f" in {seconds:.1f} s"
            spent = time.perf_counter() - self.t0 if self.t0 is not None else 0.0
            print(f"sweep: point {self.skipped + self.points}/{self.total}{what}{took}; {clock(spent)} elapsed, "
                  f"eta {clock(self.eta())}", file=self.stream or sys.stderr, flush=True)

    def chunks(self, done: int, total: int) -> None:
        """Chunks of this invocation's points done (from the executor: Dask futures as they complete)."""
        if total:
            self.fraction = max(self.fraction, done / total)
        if self.progress:
            self.progress.update(self.task, chunks=f"chunks {done}/{total}")


class _EtaColumn(ProgressColumn):
    """The sweep's ETA (:meth:`Display.eta`), counting down between updates."""

    def __init__(self, display: Display):
        super().__init__()
        self.display = display

    def render(self, task) -> Text:
        return Text(clock(self.display.eta()), style="progress.remaining")


def clock(seconds: float | None) -> str:
    """Seconds as h:mm:ss, the progress bars' format (-:--:-- when unknown): the sweep's and simulate's."""
    if seconds is None or not math.isfinite(seconds) or seconds < 0:
        return "-:--:--"
    m, sec = divmod(int(round(seconds)), 60)
    return f"{m // 60}:{m % 60:02d}:{sec:02d}"
