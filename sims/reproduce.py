"""Named reproductions of the thesis' results: ``pe-jax reproduce NAME`` writes a small report
(Markdown + PNGs) that puts the thesis' numbers beside ours.

Each reproduction is a function ``(out_dir, quick) -> dict`` registered in :data:`REPRODUCTIONS`;
it writes ``out_dir/report.md`` and its pictures and returns the numbers (also saved as
``out_dir/report.json``, with the package version and the map hashes). ``quick`` shrinks sample sizes
for tests.

JAX (the kernel runs) and matplotlib (the pictures) are imported inside the reproductions that need
them, so ``reproduce --list`` and the geometry-only reproductions start without them.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

import pe_jax
from pe_jax.spec import RunSpec
from precompute import omega as O
from precompute.build import cached_geometry
from precompute.errors import PeJaxError
from precompute.omega import REACH_TOL
from precompute.starts import random_starts
from sims.maps import resolve_map

REPRODUCTIONS: dict[str, Callable[[Path, bool], dict]] = {}
TITLES: dict[str, str] = {}


def register(name: str, title: str):
    def wrap(fn):
        REPRODUCTIONS[name] = fn
        TITLES[name] = title
        return fn

    return wrap


def _geom(name: str):
    if name not in _GEOMS:
        _GEOMS[name] = cached_geometry(resolve_map(name))
    return _GEOMS[name]


_GEOMS: dict = {}


def _markdown_table(header: list[str], rows: list[list]) -> list[str]:
    def cell(x):
        if isinstance(x, float):
            return f"{x:.6g}"
        return str(x)

    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(cell(x) for x in r) + " |" for r in rows]
    return out


def _figure(w: float = 6.4, h: float = 4.0):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=150, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def run(name: str, out_dir: str | Path, quick: bool = False) -> dict:
    """Run reproduction ``name`` into ``out_dir`` (created); returns its numbers."""
    if name not in REPRODUCTIONS:
        raise PeJaxError(f"unknown reproduction '{name}' (known: {', '.join(REPRODUCTIONS)})")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    data = REPRODUCTIONS[name](out, quick)
    data = {"reproduction": name, "title": TITLES[name], "pe_jax_version": pe_jax.__version__, "quick": quick,
            "wall_s": time.perf_counter() - t0, **data}
    (out / "report.json").write_text(json.dumps(data, indent=1, default=_json_default) + "\n")
    return data


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(type(x))


def _write_report(out: Path, title: str, lines: list[str]) -> None:
    (out / "report.md").write_text(f"# {title}\n\n" + "\n".join(lines) + "\n")


# ----------------------------------------------------------------------------------------------
# Table 4.1 and Fig. 4.3


THESIS_TABLE_4_1 = [(0.0, 2.0, 2.0), (0.5, 1.5868, 1.64645), (1.0, 1.23931, 1.29289), (math.sqrt(3), 1.0, 0.77525)]


def spike_times(ts: np.ndarray):
    """t_e(t), t_pe(t) of the thesis' §4 example on the spike map: the evader straight up from
    (0, 4 − √3), the pursuer straight up from (0, 0), Ve = 1, Vp = 5√2/4; t_e = d(E_t, a)/Ve,
    t_pe = d(P_t, ρ)/Vp with a = (−1, 4) and ρ its prevention ray along (−1, −1), both from the
    library's exact geodesic functions. → (t_e, t_pe, geom, ray)"""
    geom = _geom("spike")
    sc = geom.spec.scenario("slower_evader")
    ve, vp = sc.ve, sc.vp
    a_idx = int(np.argmin([np.linalg.norm(v.xy - np.array([-1.0, 4.0])) for v in geom.reflex]))
    a = geom.reflex[a_idx].xy
    rays = [geom.prevention_ray(a_idx, d) for d in (0, 1)]
    want = np.array([-1.0, -1.0]) / math.sqrt(2)
    ray = max(rays, key=lambda r: float(np.dot((r.end - r.start) / np.linalg.norm(r.end - r.start), want)))
    E = np.asarray(sc.evader)[None] + np.outer(ts, [0.0, ve])
    P = np.asarray(sc.pursuer)[None] + np.outer(ts, [0.0, vp])
    t_e = geom.geodesic.distances(E, a[None])[:, 0] / ve
    d_ray, _ = geom.geodesic.to_segments(P, ray.start[None], ray.end[None])
    return t_e, d_ray[:, 0] / vp, geom, ray


@register("table-4.1", "Table 4.1 and Fig. 4.3: the slower evader on the spike map")
def table_4_1(out: Path, quick: bool) -> dict:
    ts = np.array([r[0] for r in THESIS_TABLE_4_1])
    t_e, t_pe, geom, _ = spike_times(ts)
    rows = [{"t": float(t), "t_e": float(e), "t_pe": float(p), "thesis_t_e": te, "thesis_t_pe": tpe,
             "abs_err_t_e": abs(float(e) - te), "abs_err_t_pe": abs(float(p) - tpe)}
            for (t, te, tpe), e, p in zip(THESIS_TABLE_4_1, t_e, t_pe)]
    curve_t = np.linspace(0.0, math.sqrt(3), 60 if quick else 400)
    ce, cp = spike_times(curve_t)[:2]
    below = curve_t[(ce < cp - 1e-12)]
    fig = _figure()
    ax = fig.add_subplot()
    ax.plot(curve_t, ce, color="#d62728", label="$t_e(R_A)$ = d(E, a) / Ve")
    ax.plot(curve_t, cp, color="#1f4fbf", ls="--", label="$t_{pe}(R_{A'})$ = d(P, ρ) / Vp")
    if len(below):
        ax.axvspan(below.min(), below.max(), color="#d62728", alpha=0.08, label="$t_e < t_{pe}$: escape possible")
    ax.plot(ts, [r[1] for r in THESIS_TABLE_4_1], "o", mfc="none", color="k", label="thesis Table 4.1")
    ax.plot(ts, [r[2] for r in THESIS_TABLE_4_1], "o", mfc="none", color="k")
    ax.set_xlabel("t (both players moving straight up, towards k)")
    ax.set_ylabel("time to reach (time units)")
    ax.set_title("Fig. 4.3 on spike: Ve = 1, Vp = 5√2/4")
    ax.legend(fontsize=8)
    fig.savefig(out / "fig-4.3.png")
    lines = ["Evader straight up from (0, 4 − √3), pursuer straight up from (0, 0), Ve = 1, Vp = 5√2/4; "
             "geodesics from `precompute.geodesic` (exact).", "",
             *_markdown_table(["t", "t_e (ours)", "t_e (thesis)", "|err|", "t_pe (ours)", "t_pe (thesis)", "|err|"],
                              [[r["t"], r["t_e"], r["thesis_t_e"], r["abs_err_t_e"], r["t_pe"], r["thesis_t_pe"],
                                r["abs_err_t_pe"]] for r in rows]),
             "", f"t_e < t_pe for t in ({below.min():.3f}, {below.max():.3f}) (thesis: up to t ≈ 1.3)." if len(below)
             else "", "", "![Fig. 4.3](fig-4.3.png)"]
    _write_report(out, TITLES["table-4.1"], lines)
    return {"rows": rows, "map_sha256": geom.spec.sha256,
            "escape_window": [float(below.min()), float(below.max())] if len(below) else None}


# ----------------------------------------------------------------------------------------------
# Fig. 5.4 and Fig. 6.5: Ω-borders


@register("fig-5.4", "Fig. 5.4: Ω-borders on zigzag4 at Vp = Ve, for the longest path and for all paths")
def fig_5_4(out: Path, quick: bool) -> dict:
    from sims.draw import draw_omega, draw_steps

    geom = _geom("zigzag4")
    legs = O.leg_distances(geom)
    paths = O.tree_paths(geom)
    longest = max(paths, key=lambda p: len(p.states))
    one = O.compute_omega(geom, 1.0, "thesis", legs=legs, paths=[longest])
    every = O.compute_omega(geom, 1.0, "thesis", legs=legs, paths=paths)
    fixed = O.compute_omega(geom, 1.0, "fixedpoint", legs=legs)
    draw_omega(one, out / "omega-longest-path.png")
    draw_omega(every, out / "omega-all-paths.png")
    draw_steps(geom, longest, legs, 1.0, out / "refinement-longest-path.png")

    def kept(res):
        return {f"{v}({'ccw' if d == 0 else 'cw'})": float(m.mean()) for (v, d), m in sorted(res.masks.items())}

    lines = [f"zigzag4: {geom.num_reflex} reflex vertices, {geom.num_regions} regions; {len(paths)} tree paths "
             f"(thesis: 20 simple paths); longest path {longest} ({len(longest.states)} states).", "",
             "Fraction of each prevention ray kept in Ω at Vp = Ve:", "",
             *_markdown_table(["state", "longest path", "all tree paths", "fixed point"],
                              [[s, kept(one)[s], kept(every)[s], kept(fixed)[s]] for s in kept(one)]),
             "", "![longest path](omega-longest-path.png)", "", "![all paths](omega-all-paths.png)", "",
             "![refinement of the longest path](refinement-longest-path.png)"]
    _write_report(out, TITLES["fig-5.4"], lines)
    return {"paths": len(paths), "longest_path": str(longest), "kept_longest": kept(one), "kept_all": kept(every),
            "kept_fixed_point": kept(fixed), "empty_all": [list(s) for s in every.empty_states()],
            "map_sha256": geom.spec.sha256}


@register("fig-6.5", "Fig. 6.5: Ω for the 5-cycle of pillar5 and the iterations it needs")
def fig_6_5(out: Path, quick: bool) -> dict:
    from sims.draw import draw_omega, draw_steps

    geom = _geom("pillar5")
    legs = O.leg_distances(geom)
    cycles = [p for p in O.simple_paths(geom, 5) if p.cycle and len(p.states) == 5]
    if not cycles:
        raise PeJaxError("pillar5 has no 5-cycle among its simple paths")
    cycle = cycles[0]
    tol = REACH_TOL * geom.spec.tol.scale
    rows = []
    for ratio in (0.8, 1.0, 1.2, 1.5, 2.0):
        t0 = time.perf_counter()
        r = O.refine_path(cycle, legs, ratio, tol)
        rows.append({"ratio": ratio, "iterations": r.iterations, "cap_hit": r.cap_hit, "seconds": time.perf_counter() - t0,
                     "omega_1_kept": float(r.final[0].mean()), "empty": not r.final[0].any()})
    draw_steps(geom, cycle, legs, 1.2, out / "cycle-refinement.png")
    res = O.compute_omega(geom, 1.2, "fixedpoint", legs=legs)
    draw_omega(res, out / "omega-fixed-point.png")
    lines = [f"pillar5: {len(cycles)} five-cycles among the simple paths; the first is {cycle}.",
             "Algorithms 1–3 on the cycle: repeat with Ω_{n+1} ← Ω_1 until Ω_1 stops shrinking or empties.", "",
             "The thesis (§6.5): the tour 1 → 2 → 3 → 4 → 5 → 1 converged in 2 iterations, its Ω in 45 ms.", "",
             *_markdown_table(["Vp/Ve", "iterations", "time (ms)", "Ω_1 kept (fraction of ρ)", "empty"],
                              [[r["ratio"], r["iterations"], f"{r['seconds'] * 1e3:.2g}", r["omega_1_kept"], r["empty"]]
                               for r in rows]),
             "", "![refinement of the cycle at Vp/Ve = 1.2](cycle-refinement.png)", "",
             "![Ω at Vp/Ve = 1.2 (fixed point)](omega-fixed-point.png)"]
    _write_report(out, TITLES["fig-6.5"], lines)
    return {"cycle": str(cycle), "cycles": len(cycles), "rows": rows, "map_sha256": geom.spec.sha256}


# ----------------------------------------------------------------------------------------------
# Table 6.1: precompute and S-set update times


THESIS_TABLE_6_1 = {
    "zigzag4": {"reflex": 4, "paths": 20, "regions": 12, "omega_s": 0.080, "s_mean_s": 5.5e-3, "s_worst_s": 10e-3},
    "office58_tree": {"reflex": 58, "paths": 928, "regions": 257, "omega_s": 232.0, "s_mean_s": 1.51, "s_worst_s": 2.2},
}


def _update_times(geom, tensors, batch: int, calls: int) -> tuple[float, float]:
    """Mean and worst seconds per S-set pursuer update: one jitted kernel step (random-walk evader,
    S-set pursuer, field geodesics) on ``batch`` trajectories, timed call by call, divided by batch."""
    import jax

    import pe_jax.kernel as K
    from pe_jax.simulate import kernel_setup

    spec = RunSpec(vp=1.0, ve=1.0, dt=0.05, steps=1, n=batch, seed=0)
    t, cfg, prm, dtype = kernel_setup(geom, tensors, spec)
    E0, P0 = random_starts(geom, batch, np.random.default_rng(0))
    s = K.initial_state(E0.astype(dtype), P0.astype(dtype), np.zeros(batch, dtype))
    one = jax.jit(jax.vmap(lambda st, z: K.step(cfg, prm, t, st, z, 0.0, 1), in_axes=(0, 0)))
    z = np.random.default_rng(1).standard_normal((calls + 1, batch)).astype(dtype)
    s = jax.block_until_ready(one(s, z[0]))  # compile
    times = []
    for k in range(calls):
        t0 = time.perf_counter()
        s = jax.block_until_ready(one(s, z[k + 1]))
        times.append((time.perf_counter() - t0) / batch)
    return float(np.mean(times)), float(np.max(times))


@register("table-6.1", "Table 6.1: Ω precompute and S-set update times on zigzag4 and office58_tree")
def table_6_1(out: Path, quick: bool) -> dict:
    from pe_jax.simulate import cached_tensors

    rows = []
    for name, th in THESIS_TABLE_6_1.items():
        geom = _geom(name)
        t0 = time.perf_counter()
        res = O.compute_omega(geom, 1.0, "thesis", "tree")
        omega_s = time.perf_counter() - t0
        tensors, _ = cached_tensors(geom, 1.0, 1.0)
        single = _update_times(geom, tensors, 1, 10 if quick else 100)
        batched = _update_times(geom, tensors, 256 if quick else 4096, 3 if quick else 10)
        rows.append({"map": name, "reflex": geom.num_reflex, "paths": res.paths["total"],
                     "regions": geom.num_regions, "omega_s": omega_s, "s_mean_single_s": single[0],
                     "s_worst_single_s": single[1], "s_mean_batched_s": batched[0], "s_worst_batched_s": batched[1],
                     "thesis": th, "map_sha256": geom.spec.sha256, "path_info": res.paths})
    lines = ["Ours: Ω by the thesis' per-path refinement over the tree paths at Vp = Ve; the S-set update is "
             "one kernel step (random-walk evader, S-set pursuer with 32 headings, field geodesics, float32) — "
             "timed call by call on one trajectory, and on a batch (time per trajectory). The thesis' numbers "
             "come from its own machine (2012); compare orders of magnitude.", "",
             *_markdown_table(
                 ["map", "reflex", "paths (ours / thesis)", "regions (ours / thesis)", "Ω s (ours / thesis)",
                  "S mean, 1 traj", "S worst, 1 traj", "S mean, batched", "S mean / worst (thesis)"],
                 [[r["map"], r["reflex"], f"{r['paths']} / {r['thesis']['paths']}",
                   f"{r['regions']} / {r['thesis']['regions']}", f"{r['omega_s']:.3g} / {r['thesis']['omega_s']:g}",
                   f"{r['s_mean_single_s'] * 1e3:.3g} ms", f"{r['s_worst_single_s'] * 1e3:.3g} ms",
                   f"{r['s_mean_batched_s'] * 1e6:.3g} µs",
                   f"{r['thesis']['s_mean_s'] * 1e3:g} / {r['thesis']['s_worst_s'] * 1e3:g} ms"] for r in rows]),
             "", "Paths differ from the thesis' because its office map's RVG tree was cut differently (README)."]
    _write_report(out, TITLES["table-6.1"], lines)
    return {"rows": rows}


# ----------------------------------------------------------------------------------------------
# Prop. 4.2: the non-shortest-path evader


def _scenario_run(geom, ratio: float, evader: str, pursuer: str, steps: int, dt: float, trace: bool = False):
    """One deterministic run from the spike scenario (Ve = 1, Vp = ratio), exact geodesics."""
    from pe_jax.simulate import cached_tensors, run

    spec = RunSpec(vp=ratio, ve=1.0, dt=dt, steps=steps, n=1, seed=0, evader=evader, pursuer=pursuer,
                   scenario="slower_evader", geodesic="exact", trace_stride=1 if trace else 0)
    tensors, _ = cached_tensors(geom, ratio, 1.0, field=False)
    traces: dict = {}
    res = run(geom, tensors, spec, traces=traces)
    return {k: v[0].item() for k, v in res.items()}, traces


@register("prop-4.2", "Prop. 4.2: the evader that does not take the shortest path escapes the classic pursuer")
def prop_4_2(out: Path, quick: bool) -> dict:
    geom = _geom("spike")
    sc = geom.spec.scenario("slower_evader")
    ratio0 = sc.vp / sc.ve
    dt = 0.05
    steps = 150 if quick else 400
    pairs = [("adversary", "classic"), ("shortest_escape", "classic"), ("adversary", "s_set"),
             ("shortest_escape", "s_set")]
    rows = []
    for ev, pu in pairs:
        r, _ = _scenario_run(geom, ratio0, ev, pu, steps, dt)
        rows.append({"evader": ev, "pursuer": pu, "escaped": bool(r["escaped"]),
                     "escape_time": r["escape_step"] * dt if r["escaped"] else None,
                     "s_empty_steps": int(r["s_empty_steps"])})
    # how fast must the S-set pursuer be against the adversary? the start is deterministic: bracket it
    grid = np.round(np.arange(0.6, 2.0001, 0.2 if quick else 0.05), 6)
    sweep = []
    for ratio in grid:
        r, _ = _scenario_run(geom, float(ratio), "adversary", "s_set", steps, dt)
        sweep.append({"ratio": float(ratio), "escaped": bool(r["escaped"]),
                      "escape_time": r["escape_step"] * dt if r["escaped"] else None})
    holds = [s["ratio"] for s in sweep if not s["escaped"]]
    least = None
    for k, s in enumerate(sweep):  # the least ratio from which it holds at every larger ratio of the grid
        if all(not x["escaped"] for x in sweep[k:]):
            least = s["ratio"]
            break
    below = max([s["ratio"] for s in sweep if s["escaped"] and (least is None or s["ratio"] < least)], default=None)
    fig = _figure(6.4, 3.2)
    ax = fig.add_subplot()
    ax.plot([s["ratio"] for s in sweep], [1.0 if s["escaped"] else 0.0 for s in sweep], "o-", color="#d62728")
    ax.axvline(ratio0, color="k", ls=":", label=f"thesis' Vp/Ve = 5√2/4 ≈ {ratio0:.4f}")
    ax.set_yticks([0, 1], ["holds", "escapes"])
    ax.set_xlabel("Vp/Ve")
    ax.set_title(f"adversary vs S-set pursuer from the spike scenario ({steps} steps of {dt})")
    ax.legend(fontsize=8)
    fig.savefig(out / "s-set-vs-adversary.png")
    lines = [f"Spike scenario `slower_evader`: evader {tuple(sc.evader)}, pursuer {tuple(sc.pursuer)}, Ve = 1, "
             f"Vp = 5√2/4; dt = {dt}, {steps} steps, exact geodesics; every policy is deterministic from this "
             "start, so one trajectory per row.", "",
             *_markdown_table(["evader", "pursuer", "escaped", "escape time", "S-empty steps"],
                              [[r["evader"], r["pursuer"], r["escaped"], r["escape_time"], r["s_empty_steps"]]
                               for r in rows]),
             "", "The thesis' claim: the evader that heads for k (not the shortest path to either escape) escapes "
             "the classic pursuer, which goes for the nearest prevention region of the most urgent escape.", "",
             f"S-set pursuer against the adversary over Vp/Ve ∈ [{grid[0]:g}, {grid[-1]:g}] (step {grid[1] - grid[0]:.2g}): "
             + (f"holds from Vp/Ve = {least:g} on (escapes at {below:g})." if least is not None and below is not None
                else f"holds at every ratio from {least:g}." if least is not None else "escapes at every ratio."),
             "", "![sweep](s-set-vs-adversary.png)"]
    _write_report(out, TITLES["prop-4.2"], lines)
    return {"ratio": ratio0, "dt": dt, "steps": steps, "rows": rows, "sweep": sweep,
            "s_set_holds_from": least, "s_set_escapes_at": below, "holds": holds, "map_sha256": geom.spec.sha256}


# ----------------------------------------------------------------------------------------------
# Fig. 6.1: a waypoint evader on zigzag4 against the S-set pursuer


#: zigzag4's corridor runs from (0, 0.5) to (15, 10.5); "down" is towards its start, "up" towards its end.
FIG_6_1_START = ((8.0, 5.5), (5.5, 5.5))
FIG_6_1_WAYPOINTS = ((5.5, 1.5), (12.5, 10.5), (5.5, 1.5))


@register("fig-6.1", "Fig. 6.1: zigzag4, Vp = Ve, an evader going down, up and down again against the S-set pursuer")
def fig_6_1(out: Path, quick: bool) -> dict:
    from pe_jax.simulate import cached_tensors
    from sims.figures import draw_snapshots, plot_threat_times, run_one

    geom = _geom("zigzag4")
    dt = 0.05
    steps = 120 if quick else 900
    spec = RunSpec(vp=1.0, ve=1.0, dt=dt, steps=steps, n=1, seed=0, evader="waypoints", pursuer="s_set",
                   waypoints=FIG_6_1_WAYPOINTS, start=FIG_6_1_START)
    tensors, meta = cached_tensors(geom, 1.0, 1.0)
    results, E_path, P_path, traces = run_one(geom, tensors, spec)
    escaped = bool(results["escaped"][0])
    last = int(results["escape_step"][0]) if escaped else steps
    shots = sorted({0, *np.linspace(0, last, 6 if quick else 8).round().astype(int).tolist()})
    draw_snapshots(geom, tensors, spec, E_path, P_path, shots, out / "snapshots.png", results=results)
    plot_threat_times(traces, dt, out / "threat-times.png", trajectory=0, escape_step=results["escape_step"])
    lines = [f"zigzag4, Vp = Ve = 1, dt = {dt}, {steps} steps; the evader starts at {FIG_6_1_START[0]} and visits "
             f"the waypoints {', '.join(map(str, FIG_6_1_WAYPOINTS))} (down the corridor, up to its far end, down "
             f"again) along geodesics; the S-set pursuer starts at {FIG_6_1_START[1]}.", "",
             f"Escaped: {escaped}" + (f" at t = {results['escape_step'][0] * dt:g}" if escaped else "") +
             f"; S-empty steps: {int(results['s_empty_steps'][0])}; least min-slack: {float(results['min_slack'][0]):.4g}.",
             "", "The thesis' Fig. 6.1 shows the S-set pursuer keeping this evader in view; its S sets shrink as the "
             "evader nears a reflex vertex and flip to the other side when it turns back.", "",
             "![S-set snapshots](snapshots.png)", "", "![most urgent threat's t_e, t_pe](threat-times.png)"]
    _write_report(out, TITLES["fig-6.1"], lines)
    return {"escaped": escaped, "escape_step": int(results["escape_step"][0]),
            "s_empty_steps": int(results["s_empty_steps"][0]), "min_slack": float(results["min_slack"][0]),
            "snapshot_steps": shots, "map_sha256": geom.spec.sha256, "tensors": meta}


# ----------------------------------------------------------------------------------------------
# verify: the guarantee checked on every bundled map (issue 12, point 4)

#: The maps the verify target covers (None: every bundled map, sims/maps/*.geojson).
VERIFY_MAPS: tuple[str, ...] | None = None
#: The quick (smoke-test) plan: few short trajectories, one refinement step and heading count.
VERIFY_QUICK = {"n": 64, "steps": 40, "refine_n": 32, "sample": 4, "factors": (2,), "headings": (16,),
                "exact": False, "draw": 1}
#: The full plan: pe-jax verify's defaults.
VERIFY_FULL: dict = {}


@register("verify", "The guarantee at scale: guarded S-set pursuer, counterexamples and refinement on every bundled map")
def verify_all(out: Path, quick: bool) -> dict:
    from sims import verify as V
    from sims.maps import bundled_maps

    plan = V.VerifyPlan(**(VERIFY_QUICK if quick else VERIFY_FULL))
    maps = list(VERIFY_MAPS or bundled_maps(large=False))
    rows = []
    for name in maps:
        data = V.verify_map(name, out / name, plan, force=True)
        esc = sum(p["tally"]["escaped"]["count"] for p in data["points"])
        n = sum(p["tally"]["n"] for p in data["points"])
        rows.append({"map": name, "map_sha256": data["map_sha256"], "critical_ratio": data["critical_ratio"],
                     "ratios": data["ratios"], "n": n, "escaped": esc,
                     "type1": sum(p["tally"]["by_kind"]["type1"]["count"] for p in data["points"]),
                     "type2": sum(p["tally"]["by_kind"]["type2"]["count"] for p in data["points"]),
                     "counterexamples": data["verdict"]["counterexamples"],
                     "counterexamples_real": data["verdict"]["counterexamples_real"],
                     "verdict": data["verdict"]["kind"], "verdict_text": data["verdict"]["text"],
                     "wall_s": data["wall_s"]})
    lines = [f"`pe-jax verify` on {len(maps)} map{'s' if len(maps) != 1 else ''} ({'quick: ' if quick else ''}{plan.n} trajectories per ratio and "
             f"evader, {plan.steps} steps of Δt = {plan.dt:g}; evaders {', '.join(plan.evaders)}); each map's "
             "report is in its folder.", "",
             *_markdown_table(["map", "critical ratio", "ratios", "trajectories", "escaped", "type 1", "type 2",
                               "counterexamples (not artefacts)", "verdict", "s"],
                              [[f"[{r['map']}]({r['map']}/report.md)", r["critical_ratio"],
                                ", ".join(f"{x:g}" for x in r["ratios"]), r["n"], r["escaped"], r["type1"], r["type2"],
                                f"{r['counterexamples']} ({r['counterexamples_real']})", r["verdict"],
                                f"{r['wall_s']:.0f}"] for r in rows]),
             "", "Verdicts: none (no counterexample), artefact (every counterexample is the kernel letting the "
             "evader through a wall or an escape exact geometry does not confirm), discretisation (they vanish at "
             "the finest Δt), gap (they persist)."]
    _write_report(out, TITLES["verify"], lines)
    return {"maps": rows, "plan": dict(VERIFY_QUICK if quick else VERIFY_FULL)}
