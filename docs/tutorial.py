# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # pe-jax tutorial: from a map of one's own to escape probabilities
#
# A pursuer P tries to keep an evader E under **strong mutual visibility** in a polygonal map W:
# some convex region of the partition holding P must be MVG-adjacent to a region holding E. The
# evader **escapes** when that fails. pe-jax builds the geometry of the thesis' surveillance
# method (the convex partition by inflection rays and bitangents, the graphs MVG, AG and RVG, the
# Ω-borders) and simulates batches of games with the S-set pursuer in JAX.
#
# This tutorial goes from a GeoJSON file to
#
# 1. the picture of the convex partition,
# 2. one batch of trajectories, its summary and a picture of some trajectories on the map,
# 3. the escape probability against the speed ratio Vp/Ve (a small sweep).
#
# It is a [jupytext](https://jupytext.readthedocs.io) script: open it in Jupyter with jupytext
# installed (`pip install 'pe-jax[notebook]'`, then "Open as notebook"), or run it as plain
# Python: `python docs/tutorial.py`. It writes its pictures and tables into the directory named by
# `PE_JAX_TUTORIAL_OUT` (default `out/tutorial`), rewriting its own pictures on a rerun; the sweep
# there resumes, and refuses to mix runs of other sizes. `PE_JAX_TUTORIAL_MAP` runs it on another
# map; `PE_JAX_TUTORIAL_QUICK=1` makes every size tiny (a smoke test).

# %%
import json
import os
from pathlib import Path

import sims as pe
from sims.draw import draw_map
from sims.trajectories import draw_trajectories, pick_trajectories, trajectory_paths, write_geojson

# docs/ is this file's folder (Jupyter runs a notebook in its own folder, where __file__ is unset)
HERE = Path(globals().get("__file__", "tutorial.py")).resolve().parent
MAP = Path(os.environ.get("PE_JAX_TUTORIAL_MAP", HERE / "examples" / "gallery.geojson"))
OUT = Path(os.environ.get("PE_JAX_TUTORIAL_OUT", "out/tutorial"))
QUICK = os.environ.get("PE_JAX_TUTORIAL_QUICK", "") not in ("", "0")
# small sizes: the whole tutorial runs in well under a minute on a laptop's CPU
N, STEPS = (16, 20) if QUICK else (128, 120)  # trajectories per batch, time steps T of dt = 0.05
RATIOS = [1.5] if QUICK else [1.0, 1.5, 2.0, 3.0]  # Vp/Ve of the sweep
VP, VE = 1.5, 1.0  # the speeds of the single batch (Vp/Ve = 1.5, also a point of the sweep)
OUT.mkdir(parents=True, exist_ok=True)


def show(path):
    """Display a picture in Jupyter; print its path when run as a script."""
    try:
        get_ipython  # noqa: F821 (defined only inside IPython and Jupyter)
    except NameError:
        print(f"wrote {path}")
        return
    from IPython.display import Image, display

    display(Image(filename=str(path)))


# %% [markdown]
# ## 1. A map of one's own
#
# A map is a GeoJSON Feature (or a FeatureCollection with one Feature) whose geometry is one
# Polygon: the outer wall first, then any holes (pillars, showcases). Coordinates are in map
# units; orientation does not matter and the closing point may be repeated. The properties name
# the map and may define scenarios (start positions and speeds). `docs/examples/gallery.geojson`
# is a 16 × 9 gallery with one square pillar and a slanted wall:
#
# ```json
# {"type": "Feature",
#  "properties": {"name": "gallery",
#                 "scenarios": [{"name": "guard_by_the_door", "evader": [13, 7], "pursuer": [12, 2],
#                                "ve": 1.0, "vp": 1.5}]},
#  "geometry": {"type": "Polygon", "coordinates": [
#      [[0, 0], [9, 0], [7.1, 4.1], [7.6, 4.3], [9.6, 0], [16, 0], [16, 9], [0, 9], [0, 0]],
#      [[3.2, 4.8], [3.2, 6.2], [4.6, 6.2], [4.6, 4.8], [3.2, 4.8]]]}}
# ```
#
# `pe.load_map` reads and validates it (a bundled map's name, such as `"spike"`, works too; a
# malformed map raises `pe.PeJaxError` with one line naming the problem).

# %%
spec = pe.load_map(MAP)
print(f"{spec.name}: area {spec.polygon.area:g}, {len(spec.holes)} hole(s), scenarios "
      f"{[s.name for s in spec.scenarios]}, SHA-256 {spec.sha256[:12]}…")

# %% [markdown]
# ## 2. The geometry and the convex partition
#
# `pe.build` derives everything the method needs: the reflex vertices, their inflection rays,
# the bitangents, the convex partition those lines cut W into, and the graphs on it. In the
# picture the numbers are the regions, red dots the reflex vertices, dashed and dash-dotted lines
# the inflection rays ρ_a and ρ_b, dotted lines the bitangents' extensions.

# %%
geom = pe.build(spec)
print(json.dumps(geom.summary(), indent=1))
show(draw_map(geom, OUT / "partition.png", labels=True))

# %% [markdown]
# ## 3. One batch of games
#
# `pe.simulate` runs `n` trajectories of `steps` steps from random starts (uniform in W with
# surveillance holding at t = 0), a random-walk evader against the S-set pursuer. The map tensors
# (Ω-borders and a geodesic distance field for these speeds) are built on the first call and
# cached on disk (`~/.cache/pe-jax`, or `$PE_JAX_CACHE`); the first run also compiles the kernel.
# `trace_stride=1` keeps every step's positions, for the picture below.

# %%
res = pe.simulate(geom, vp=VP, ve=VE, n=N, steps=STEPS, seed=0, trace_stride=1)
summary = res.summary()
print(res)
print(f"P(escape by t = {STEPS * res.spec.dt:g}) = {summary['escape_prob']:.3f} "
      f"[{summary['ci_low']:.3f}, {summary['ci_high']:.3f}] (Wilson 95 %); "
      f"type 2 (around a reflex vertex): {summary['by_kind']['type2']['escaped']}, "
      f"type 1: {summary['by_kind']['type1']['escaped']}; S-empty rate {summary['s_empty_rate']:.3f}")
(OUT / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")  # map hash, parameters, seed, version

# %% [markdown]
# `res` maps each per-trajectory column to a NumPy array of shape (n,): `res["escaped"]`,
# `res["escape_step"]` (−1: no escape), `res["E0_x"]`, … With pandas installed
# (`pip install 'pe-jax[pandas]'`), `res.to_pandas()` gives the table as a DataFrame.

# %%
print("columns:", ", ".join(res))
print("escape steps of the escaped:", res["escape_step"][res["escaped"]])
try:
    print(res.to_pandas()[["trajectory", "escaped", "escape_step", "escape_kind", "min_slack"]].head())
except pe.PeJaxError as e:  # pandas is an optional extra
    print(e)

# %% [markdown]
# ## 4. Trajectories on the map
#
# A few trajectories of the batch over the partition, picked to show each outcome (escaped
# around a reflex vertex, escaped across a partition line, not escaped): the evader's path solid,
# the pursuer's dashed, crosses where the evader escaped. The same paths go to a GeoJSON file of
# LineStrings with each trajectory's results as properties, for GIS tools.

# %%
paths = trajectory_paths(geom, res, pick_trajectories(res, 6), traces=res.traces, spec=res.spec)
show(draw_trajectories(geom, res, OUT / "trajectories.png", paths=paths, spec=res.spec))
print(f"wrote {write_geojson(paths, OUT / 'trajectories.geojson')}")

# %% [markdown]
# ## 5. Escape probability against Vp/Ve
#
# `pe.sweep_ratios` runs the same batch at each speed ratio (vp = ratio·ve, the same seed, so
# each ratio sees the same starts) and writes a directory: `summary.csv` (one row per ratio),
# the per-trajectory tables, `manifest.json` (the map's SHA-256, every parameter, the versions),
# and the plots `escape_probability.png` and `survival.png`. Rerunning it reuses finished
# points. The dashed line in the plot is the environment-only critical ratio: below it some
# Ω-border is empty, so the S set can vanish whatever the pursuer does.

# %%
sw = pe.sweep_ratios(geom, RATIOS, OUT / "sweep", n=N, steps=STEPS, seed=0)
curve = sw.curve()
for r, p, lo, hi in zip(curve["ratio"], curve["escape_prob"], curve["ci_low"], curve["ci_high"]):
    print(f"Vp/Ve = {r:<4g} P(escape) = {p:.3f} [{lo:.3f}, {hi:.3f}]")
# the sweep's point at Vp/Ve = 1.5 replays the batch of section 3: same settings, seed, starts and noise
same = next(row for row in sw.rows if row["ratio"] == VP / VE)
print(f"at Vp/Ve = {VP / VE:g}: the sweep {same['escaped']} of {same['n']} escaped, the batch above "
      f"{summary['escaped']} of {summary['n']}")
show(sw.out_dir / "escape_probability.png")

# %% [markdown]
# ## Where next
#
# - `pe.simulate(..., evader="adversary")` or `"shortest_escape"` for planning evaders;
#   `guard="eq31"` for the guarded S set; `starts="guarded"` for ratio studies (every pursuer
#   then starts where the method says it can hold the evader);
# - `pe.sweep_ratios(..., pairs=[("random_walk", "s_set"), ("adversary", "s_set")])` for
#   several evaders, `executor="dask"` for a cluster (docs/cluster.md);
# - the command line does the same from a shell: `pe-jax simulate`, `pe-jax sweep`, `pe-jax draw`
#   (README.md, "A short tour"); the step is specified in docs/step.md.
