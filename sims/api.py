"""The public Python API of pe-jax: from a map to escape probabilities in a few calls.

::

    import sims as pe

    geom = pe.build("docs/examples/gallery.geojson")   # or a bundled map's name: "spike"
    res = pe.simulate(geom, vp=1.5, ve=1.0, n=256, steps=200, seed=0)
    res.summary()["escape_prob"], res["escape_step"][:5]
    sw = pe.sweep_ratios(geom, [1.0, 1.5, 2.0], "out/my-sweep", n=256, steps=200)
    sw.curve()["escape_prob"]

Every function here wraps the code the command line runs (``pe-jax simulate`` and ``pe-jax sweep``),
so a run made here gives the rows that command writes for the same settings and seed:

- :func:`load_map` — a bundled map's name or a ``.geojson``/``.wkt`` file → a validated
  :class:`~precompute.mapio.MapSpec` (:func:`sims.maps.resolve_map`);
- :func:`build` — the map's geometry: convex partition, MVG, AG, RVG, threats
  (:func:`precompute.build.build_geometry`, through its on-disk cache);
- :func:`map_tensors` — Ω-borders and the kernel's map tensors for speeds (Vp, Ve), with the
  distance field, through the on-disk cache (:func:`pe_jax.simulate.cached_tensors`);
- :func:`simulate` — a batch of n trajectories (:func:`pe_jax.simulate.run` with a
  :class:`~pe_jax.spec.RunSpec`) → a :class:`Result`;
- :func:`summarise` — escape probability with its Wilson interval, escape kinds, time-to-escape
  quantiles, S-empty rate (:func:`sims.stats.summarise`) and what identifies the run;
- :func:`sweep_ratios` — a Monte Carlo sweep over Vp/Ve written to a directory, resumable
  (:func:`sims.sweep.run_sweep`) → a :class:`SweepResult`.

Errors a caller can cause (an unknown map, a negative speed, a start outside W, an unknown setting)
raise :class:`~precompute.errors.PeJaxError` with one line naming the problem. Units: positions and
lengths in map units, speeds in map units per time unit, ``dt`` in time units; a trajectory's
``escape_step`` counts steps of ``dt`` (−1: no escape within ``steps``).

Importing this module imports neither JAX nor matplotlib nor pandas: each is imported by the
function that needs it (JAX by :func:`map_tensors`, :func:`simulate` and :func:`sweep_ratios`;
pandas, an optional extra ``pe-jax[pandas]``, by ``to_pandas``).
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pe_jax.spec import RunSpec, default
from precompute.build import MapGeometry, cached_geometry
from precompute.errors import PeJaxError
from precompute.mapio import MapSpec
from sims import stats
from sims.maps import resolve_map

if TYPE_CHECKING:  # type names only: importing them here would import JAX or pandas
    import pandas

    from precompute.maptensors import MapTensors

__all__ = ["PeJaxError", "Result", "RunSpec", "SweepResult", "build", "load_map", "map_tensors", "simulate",
           "summarise", "sweep_ratios"]

_PANDAS_HINT = "pandas is not installed; install the extra with: pip install 'pe-jax[pandas]'"
_SETTINGS = tuple(f.name for f in dataclasses.fields(RunSpec))


# ----------------------------------------------------------------------------------------------
# the map and its geometry


def load_map(map_ref: str | Path | MapSpec) -> MapSpec:
    """A validated map W from ``map_ref``: a bundled map's name (``sims.bundled_maps()``), a path
    to a ``.geojson`` / ``.wkt`` file of one's own, or a MapSpec (returned as it is).

    Repairs made while reading (duplicate or collinear vertices, ...) are issued as Python
    warnings. The MapSpec holds the rings (exterior ccw, holes cw; map units), the scenarios,
    the name and the SHA-256 of the source text, which every result records.
    Raises PeJaxError (a MapError) for an unknown name, a missing file or a malformed map."""
    if isinstance(map_ref, MapSpec):
        return map_ref
    spec = resolve_map(str(map_ref))
    for w in spec.warnings:
        warnings.warn(f"{spec.name}: {w}", stacklevel=2)
    return spec


def build(map_ref: str | Path | MapSpec | MapGeometry) -> MapGeometry:
    """The geometry of the thesis for a map (anything :func:`load_map` takes, or a MapGeometry,
    returned as it is): reflex vertices, inflection rays, bitangents, the convex partition into
    ``num_regions`` regions, the graphs AG, MVG (``mvg_mat``, (R, R) bool) and RVG, geodesics and
    the threat table. ``geom.summary()`` gives the counts, ``geom.spec`` the map. Built once per map
    and kept in the on-disk cache, as the command line does (:func:`precompute.build.cached_geometry`)."""
    if isinstance(map_ref, MapGeometry):
        return map_ref
    return cached_geometry(load_map(map_ref))


def _check_speeds(vp: float, ve: float) -> None:
    RunSpec(vp=vp, ve=ve).validate()  # the run's own check: positive and finite, one line


def map_tensors(geom: MapGeometry, vp: float, ve: float, *, method: str = "fixedpoint", paths: str = "tree",
                spacing: float | None = None, field: bool = True) -> tuple[MapTensors, dict]:
    """Ω-borders at Vp/Ve = ``vp / ve`` and the kernel's map tensors, with the geodesic distance
    field if ``field`` (what the default ``geodesic="field"`` runs read), as ``pe-jax simulate``
    builds them: cached on disk ($PE_JAX_CACHE, else ~/.cache/pe-jax) by the map's SHA-256 and every
    parameter, so the second call at the same speeds loads them.

    ``method``: "fixedpoint" (the greatest Ω, default) or "thesis" (per escape path, ``paths``
    "tree" or "simple:H"); ``spacing``: ray sample spacing in map units (default 1/200 of the longer
    side of the map's minimum-area rectangle, :func:`precompute.omega.default_spacing`).
    → (tensors, metadata): a :class:`~precompute.maptensors.MapTensors` (NumPy arrays) and a dict
    naming the map, its SHA-256, vp, ve, the method, spacing, the number of empty Ω-borders and
    the pe-jax version. Pass the pair to :func:`simulate` as ``tensors=`` to reuse it."""
    from pe_jax.simulate import cached_tensors

    _check_speeds(vp, ve)
    return cached_tensors(build(geom), float(vp), float(ve), method, paths, spacing, field=field)


# ----------------------------------------------------------------------------------------------
# one batch of trajectories


@dataclasses.dataclass(frozen=True, eq=False)
class Result(Mapping):
    """The per-trajectory results of one :func:`simulate` run: a read-only mapping from column name
    to a NumPy array of shape (n,), row i = trajectory i (``res["escaped"]``, ``list(res)``), so it
    goes wherever a results dict does (:func:`sims.stats.summarise`,
    :func:`sims.trajectories.draw_trajectories`).

    The columns (:data:`pe_jax.simulate.RESULT_COLUMNS`; docs/step.md "Escape accounting"):
    ``escaped`` (bool), ``escape_step`` / ``los_lost_step`` / ``first_s_empty_step`` (int, −1:
    never), ``s_empty_steps`` (int), ``min_slack`` (float: the least S-set slack of the run),
    ``E_x, E_y, P_x, P_y`` (the positions at the end, map units), ``E0_x … P0_y`` (the
    starts), ``start_in_s`` / ``start_guarded`` (bool), ``first_s_empty_cause`` and
    ``escape_kind`` (str, "" for none), ``escape_region`` (int), ``in_s_before_escape`` (bool),
    ``slack_before_escape`` (float, NaN without an escape).

    ``spec``: the run's settings; ``geometry``: the map's; ``tensors_meta``: what identifies the map
    tensors used; ``traces``: with ``spec.trace_stride = k > 0``, (n, m) arrays of E_x, E_y, P_x,
    P_y, the most urgent threat and its t_e, t_pe, s_empty and slack every k steps
    (:data:`pe_jax.simulate.TRACE_COLUMNS`, as :func:`pe_jax.simulate.run` fills them), else None."""

    columns: dict
    spec: RunSpec
    geometry: MapGeometry
    tensors_meta: dict = dataclasses.field(default_factory=dict)
    traces: dict | None = None

    __eq__ = object.__eq__  # identity: a Mapping's == would compare arrays
    __hash__ = object.__hash__

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.columns[name]
        except KeyError:
            raise KeyError(f"no column {name!r} (columns: {', '.join(self.columns)})") from None

    def __iter__(self) -> Iterator[str]:
        return iter(self.columns)

    def __len__(self) -> int:  # a Mapping's length: the number of columns (see .n for trajectories)
        return len(self.columns)

    @property
    def n(self) -> int:
        """The number of trajectories."""
        return len(self.columns["escaped"])

    def __repr__(self) -> str:
        k = int(np.asarray(self.columns["escaped"]).sum())
        return (f"Result({self.geometry.spec.name}: {self.n} trajectories, {self.spec.evader} vs {self.spec.pursuer}, "
                f"Vp/Ve = {self.spec.ratio:g}, {self.spec.steps} steps of {self.spec.dt:g}: {k} escaped)")

    def metadata(self) -> dict:
        """What identifies the run, as ``pe-jax simulate``'s summary.json records it: the map's name,
        SHA-256 and source, the pe-jax and JAX versions, how the starts were drawn, the geodesic mode,
        every parameter, the seed and the tensors' metadata."""
        return stats.run_record(self.spec, self.geometry.spec, self.tensors_meta)

    def summary(self) -> dict:
        """:func:`summarise` of this run: the contents of ``pe-jax simulate``'s summary.json."""
        return summarise(self)

    def to_pandas(self) -> pandas.DataFrame:
        """The per-trajectory table as a pandas DataFrame: a ``trajectory`` column, then every column,
        one row per trajectory (n rows); ``df.attrs`` holds :meth:`metadata`. Needs pandas (the extra
        ``pe-jax[pandas]``)."""
        pd = _pandas()
        df = pd.DataFrame({"trajectory": np.arange(self.n), **self.columns})
        df.attrs.update(self.metadata())
        return df


def _pandas():
    try:
        import pandas as pd
    except ImportError:
        raise PeJaxError(_PANDAS_HINT) from None
    return pd


def _run_spec(spec: RunSpec | None, settings: dict) -> RunSpec:
    """``spec`` with ``settings`` (RunSpec fields) changed, or a RunSpec of ``settings`` alone."""
    unknown = sorted(set(settings) - set(_SETTINGS))
    if unknown:
        raise PeJaxError(f"unknown run setting{'s' if len(unknown) > 1 else ''} {', '.join(unknown)} "
                         f"(known: {', '.join(_SETTINGS)})")
    for key, form in (("start", "((ex, ey), (px, py))"), ("waypoints", "((x, y), ...)")):
        if settings.get(key) is None:
            continue
        try:  # points as tuples of floats: a RunSpec is recorded as JSON and compared
            pts = np.asarray(settings[key], dtype=float)
        except (TypeError, ValueError):
            pts = np.full(1, np.nan)  # not numbers: refused below
        if pts.size % 2 or (key == "start" and pts.size != 4) or not np.isfinite(pts).all():
            raise PeJaxError(f"{key} must be finite points {form}, got {settings[key]!r}")
        settings[key] = tuple(tuple(float(v) for v in p) for p in pts.reshape(-1, 2))
    if spec is not None:
        return spec.replace(**settings)
    missing = [k for k in ("vp", "ve") if k not in settings]
    if missing:
        raise PeJaxError(f"give the speeds {' and '.join(missing)} (map units per time unit), or a RunSpec")
    return RunSpec(**settings)


def _tensors_for(geom: MapGeometry, spec: RunSpec, tensors) -> tuple[MapTensors, dict]:
    """The run's map tensors: ``tensors`` as given (a MapTensors, or :func:`map_tensors`'s pair, whose
    metadata must name this map and these speeds) or built through the cache."""
    from precompute.maptensors import MapTensors

    if tensors is None:
        return map_tensors(geom, spec.vp, spec.ve, field=spec.geodesic == "field")
    if isinstance(tensors, MapTensors):  # a NamedTuple: test it before the (tensors, meta) pair
        return tensors, {}
    t, meta = tensors
    for key, want in (("map_sha256", geom.spec.sha256), ("vp", spec.vp), ("ve", spec.ve)):
        have = meta.get(key, want)
        if not (np.isclose(have, want, rtol=1e-12, atol=0) if isinstance(want, float) else have == want):
            raise PeJaxError(f"the tensors given were built with {key} = {have!r}, this run has {want!r}: "
                             "build them with map_tensors(geom, vp, ve) for this map and these speeds")
    return t, meta


def simulate(geom, spec: RunSpec | None = None, *, tensors=None, chunk: int | None = None, **settings) -> Result:
    """Simulate a batch of trajectories of the pursuit-evasion game on a map, as ``pe-jax simulate`` does.

    ``geom``: a MapGeometry (:func:`build`), or anything :func:`load_map` takes. The run's settings
    are a :class:`~pe_jax.spec.RunSpec` ``spec`` and/or keyword ``settings`` naming its fields (which
    override ``spec``'s): ``vp``, ``ve`` (required without ``spec``), ``n`` trajectories (1024),
    ``steps`` T (500) of ``dt`` (0.05), ``seed`` (0), ``evader`` ("random_walk", "static",
    "shortest_escape", "waypoints", "rvg_tour", "adversary"), ``pursuer`` ("s_set", "static",
    "follow", "classic"), ``starts`` ("random": uniform in W with surveillance holding; "eq31",
    "s_set", "guarded"), ``start=((ex, ey), (px, py))`` for every trajectory, ``scenario`` (a
    scenario of the map), ``guard`` ("none" or "eq31"), ``geodesic`` ("field" or "exact"),
    ``trace_stride`` k (0: no traces; k: keep E, P and the most urgent threat every k steps),
    ``waypoints``, ``n_headings``, ``evader_headings``, ``turn_sigma``.

    ``tensors``: the map tensors (:func:`map_tensors`'s pair; default: built or loaded from the
    cache). ``chunk``: trajectories per kernel batch (default :data:`pe_jax.simulate.CHUNK`; memory
    only, the numbers do not depend on it).
    A trajectory's start and noise depend on the seed and its index alone, so the same settings give
    the same rows as ``pe-jax simulate`` (float32 unless JAX's x64 is enabled). → :class:`Result`.
    Raises PeJaxError on bad settings (a speed ≤ 0, a start or waypoint outside W, an unknown
    policy, setting or scenario)."""
    from pe_jax.simulate import run, run_starts
    from sims.sweep.plan import check_pairs

    spec = _run_spec(spec, dict(settings))
    spec.validate()
    check_pairs([(spec.evader, spec.pursuer)])  # the policy names, before any build
    geom = build(geom)
    if spec.start is not None or spec.scenario is not None:
        run_starts(geom, spec, 0, 1)  # the run's own checks (starts in W, the scenario exists), before tensors
    t, meta = _tensors_for(geom, spec, tensors)
    traces: dict = {}
    columns = run(geom, t, spec, **({} if chunk is None else {"chunk": chunk}), traces=traces)
    return Result(columns=columns, spec=spec, geometry=geom, tensors_meta=meta, traces=traces or None)


def summarise(result: Result | Mapping, spec: RunSpec | None = None) -> dict:
    """The summary of a run. For a :class:`Result`: escape probability ``escape_prob`` with its
    Wilson 95 % interval ``ci_low``, ``ci_high``; ``by_kind`` (type-1 and type-2 escapes, each with
    its interval); ``time_to_escape`` quantiles q10…q90 in time units, over the trajectories that
    escaped; ``s_empty_rate`` (S-empty steps per step lived); ``first_s_empty_cause``;
    ``counterexamples``; and the map's name and SHA-256, the parameters, seed and pe-jax version:
    the contents of ``pe-jax simulate``'s summary.json. For a plain mapping of result columns (a
    table read back), give its ``spec``: the statistics alone (:func:`sims.stats.summarise`)."""
    if isinstance(result, Result):
        return {**result.metadata(), **stats.summarise(result.columns, result.spec)}
    if spec is None:
        raise PeJaxError("summarise: give the RunSpec of these result columns (or pass a Result)")
    return stats.summarise(result, spec)


# ----------------------------------------------------------------------------------------------
# sweeps over Vp/Ve


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """A finished :func:`sweep_ratios`: ``rows``, one summary row per ratio × (evader, pursuer) pair
    (ratio major; the columns of :data:`sims.sweep.SUMMARY_COLUMNS`: ratio, vp, ve, evader, pursuer, n,
    escaped, escape_prob, ci_low, ci_high, escape-time quantiles in time units, s_empty_rate, ...),
    and ``out_dir``, where the sweep wrote summary.csv, escape_probability.png, survival.png,
    manifest.json (map SHA-256, parameters, seed, versions) and runs/ratio=R/EVADER-vs-PURSUER.parquet
    (every point's per-trajectory table)."""

    rows: list
    out_dir: Path

    @property
    def pairs(self) -> list[tuple[str, str]]:
        """The (evader, pursuer) pairs, in the sweep's order."""
        return list(dict.fromkeys((r["evader"], r["pursuer"]) for r in self.rows))

    def curve(self, evader: str | None = None, pursuer: str | None = None) -> dict[str, np.ndarray]:
        """One pair's escape probability against Vp/Ve (default: the first pair): arrays (m,) over its
        m ratios, ascending: ``ratio``, ``escape_prob``, ``ci_low``, ``ci_high`` (Wilson 95 %) and
        ``median_escape_time`` (time units, over escaped trajectories; NaN where none escaped)."""
        e0, p0 = self.pairs[0]
        e, p = evader or e0, pursuer or p0
        mine = sorted((r for r in self.rows if (r["evader"], r["pursuer"]) == (e, p)), key=lambda r: r["ratio"])
        if not mine:
            raise PeJaxError(f"the sweep has no pair {e} vs {p} (pairs: "
                             f"{', '.join(f'{a} vs {b}' for a, b in self.pairs)})")
        cols = ("ratio", "escape_prob", "ci_low", "ci_high", "median_escape_time")
        return {c: np.array([np.nan if r[c] is None else r[c] for r in mine], dtype=float) for c in cols}

    def to_pandas(self) -> pandas.DataFrame:
        """The rows as a pandas DataFrame (summary.csv's columns); ``df.attrs`` holds the manifest's
        parameters (map SHA-256, n, steps, seed, versions, ...). Needs pandas (``pe-jax[pandas]``)."""
        import json

        from sims.sweep import SUMMARY_COLUMNS

        pd = _pandas()
        df = pd.DataFrame(self.rows, columns=list(SUMMARY_COLUMNS))
        df.attrs.update(json.loads((self.out_dir / "manifest.json").read_text()).get("params", {}))
        return df


def sweep_ratios(geom, ratios: Sequence[float] | str, out_dir: str | Path, *,
                 pairs: Sequence[tuple[str, str]] | None = None, evader: str = default("evader"),
                 pursuer: str = default("pursuer"), n: int = default("n"), steps: int = default("steps"),
                 force: bool = False, progress: bool = False, **options) -> SweepResult:
    """A Monte Carlo sweep over the speed ratio Vp/Ve, as ``pe-jax sweep`` runs it
    (:func:`sims.sweep.run_sweep`): for each ratio r (vp = r·ve) and each (evader, pursuer) pair, n
    trajectories of ``steps`` steps with the same seed (so neighbouring ratios share their starts).

    ``geom``: a MapGeometry or anything :func:`load_map` takes. ``ratios``: numbers, or a string
    "START:STOP:STEP" (STOP included) or "R1,R2,...". ``pairs``: (evader, pursuer) names (default:
    the one pair ``evader``, ``pursuer``). ``out_dir``: where the tables, manifest and plots go
    (see :class:`SweepResult`); rerunning into it reuses finished points, and a directory holding a
    sweep with other parameters is refused unless ``force`` (which starts over). ``progress``: a
    live display on a terminal. ``options``: the rest of run_sweep's settings — ``ve`` (default
    1, or the scenario's), ``dt``, ``seed``, ``starts``, ``scenario``, ``guard``, ``geodesic``,
    ``n_headings``, ``evader_headings``, ``turn_sigma``, ``waypoints``, and where it runs:
    ``executor`` ("local" or "dask"), ``scheduler``, ``workers``, ``chunk``. → :class:`SweepResult`.
    Raises PeJaxError on bad input."""
    import inspect

    from sims.sweep import run_sweep

    known = set(inspect.signature(run_sweep).parameters) - {"map_ref", "ratios", "pairs", "n", "steps", "out_dir",
                                                           "force", "progress"}
    unknown = sorted(set(options) - known)
    if unknown:
        raise PeJaxError(f"unknown sweep option{'s' if len(unknown) > 1 else ''} {', '.join(unknown)} "
                         f"(known: {', '.join(sorted(known))})")
    pairs = [(evader, pursuer)] if pairs is None else list(pairs)
    rows = run_sweep(build(geom), ratios, pairs, n, steps, out_dir, force=force, progress=progress, **options)
    return SweepResult(rows=rows, out_dir=Path(out_dir))
