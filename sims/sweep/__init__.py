"""Monte Carlo sweeps over the velocity ratio Vp/Ve (``pe-jax sweep``).

For every ratio r of the sweep the pursuer speed is vp = r·ve; the map tensors for (vp, ve) come from
:func:`pe_jax.simulate.cached_tensors` (one build per ratio, shared by every policy pair), then every
(evader, pursuer) pair is simulated with :func:`pe_jax.simulate.run` (whole, or chunk by chunk) and
summarised with :func:`sims.stats.summarise`. Every point uses the same seed, so a point's numbers never
depend on which other points are in the sweep (with random starts the start states are the same at every
ratio: common random numbers, which also makes neighbouring ratios directly comparable).

What a sweep writes in its directory DIR:

- ``summary.csv``: tidy, one row per ratio × pair (:data:`~sims.sweep.tables.SUMMARY_COLUMNS`);
- ``runs/ratio=<r>/<evader>-vs-<pursuer>.parquet``: the per-trajectory table of every point;
- ``manifest.json``: the sweep's parameters (map name and SHA-256, n, steps, dt, seed, ve, starts or
  scenario, geodesic mode, headings, versions), the requested ratios and pairs, and every finished
  point with its summary row and wall time. It is rewritten after each point, so an interrupted sweep
  resumes where it stopped;
- ``escape_probability.png``, ``survival.png`` and ``escape_time.png`` (see
  :func:`~sims.sweep.plots.plot_escape_probability`, :func:`~sims.sweep.plots.plot_survival`,
  :func:`~sims.sweep.plots.plot_escape_time`).

Where it runs (:mod:`sims.sweep.executors`): in this process (``executor="local"``, the default) or as
tasks of (ratio, pair, trajectory chunk) on a Dask cluster (``executor="dask"``); the tables are the
same bit for bit, and the executor is recorded in the manifest's invocations, not in the parameters,
so a sweep started on one resumes on the other.

Resuming: a rerun with the same parameters skips the finished points (their rows are read back from the
manifest, bit for bit). Adding ratios or pairs keeps the finished points; any other change, the code
included (a fingerprint of the pe_jax and precompute sources), refuses to run without ``force`` and,
with it, starts over. ``summary.csv``, the plots and the returned rows cover
the requested points only; finished points outside the request stay in the manifest (and on disk), so
asking for them again costs nothing.

The modules, each importing only those below it: :mod:`~sims.sweep.run` (:func:`run_sweep` and its
live display) → :mod:`~sims.sweep.executors` (where the points are simulated) →
:mod:`~sims.sweep.manifest` (parameters, resuming), :mod:`~sims.sweep.tables` (summary rows,
``summary.csv``, Parquet) and :mod:`~sims.sweep.plots` (the figures) → :mod:`~sims.sweep.plan`
(ratios, pairs, point names, the map). Importing the package imports neither JAX, Dask, matplotlib nor
pyarrow (each module says where it does).
"""

from sims.sweep.plan import load_geometry, parse_ratios, ratio_key, table_path
from sims.sweep.run import run_sweep
from sims.sweep.tables import SUMMARY_COLUMNS, sweep_differences

__all__ = ["SUMMARY_COLUMNS", "load_geometry", "parse_ratios", "ratio_key", "run_sweep", "sweep_differences",
           "table_path"]
