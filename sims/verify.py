"""Checking the thesis' guarantee at scale (issue 12, point 4): ``pe-jax verify MAP``.

Per speed ratio (default: the map's critical ratio + 0.1, then 1.5, 2 and 3; Ve = 1, Vp = ratio) and
per evader, :func:`verify_map` runs N trajectories against the guarded S-set pursuer (``s_set``,
``guard="eq31"``) from guarded starts, counts the escapes by kind and by the cause of the first
S-empty step (with Wilson intervals), and lists every **counterexample** to the guarantee: an escape
whose previous step was in the guarded S set with a non-negative slack (docs/step.md, "Escape
accounting"; :func:`counterexample_mask`). Each counterexample is drawn (its path rerun with a trace,
:func:`draw_counterexample`) and diagnosed (:func:`diagnose`).

Refinement tells discretisation from a gap in the method: the counterexamples and a fixed sample of
the other escapes are rerun (same seed, same index, same start) at Δt/2 and Δt/4 over the same
horizon, with other pursuer heading counts K and, for the counterexamples, with exact geodesics
(:func:`refine_trajectories`); and the first ``refine_n`` trajectories of every point are rerun as a
whole at Δt/2 and Δt/4 (:func:`whole_run_refinement`), the escapes of the finest of those again with
exact geodesics (the distance field's error does not shrink with the step). :func:`verdict` reads
those numbers.

Ground truth (:func:`escape_checks`, float64, precompute's exact geometry) sets apart the escapes
that are kernel artefacts: the evader's end point outside W (the kernel moved it through a wall), or
surveillance holding at the escape state after all.

Outputs (:func:`write_outputs`): ``report.md``, ``verify.json`` (every number, the map's SHA-256,
the version, the parameters and seeds), ``escapes.csv`` (one row per escape) and one
``counterexample-*.png`` per drawn counterexample. Nothing here parses options or prints; progress
goes to a :class:`Reporter` (the command line's shows rich bars).

JAX (the kernel) and matplotlib (the pictures) are imported inside the functions that use them.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely

import pe_jax
from pe_jax.spec import ESCAPE_KINDS, S_EMPTY_CAUSES, RunSpec, default
from precompute.build import MapGeometry, cached_geometry
from precompute.errors import PeJaxError
from precompute.omega import compute_omega, critical_ratio
from precompute.tolerances import kernel_tolerance
from sims.maps import resolve_map
from sims.stats import wilson_interval

#: The evaders verify plays against the guarded pursuer by default.
DEFAULT_EVADERS = ("random_walk", "shortest_escape", "rvg_tour", "adversary")
#: Default ratios: the map's critical ratio plus this, then the fixed ones.
CRITICAL_OFFSET = 0.1
FIXED_RATIOS = (1.5, 2.0, 3.0)
#: Refinement: Δt divided by these (steps multiplied, same horizon), and these pursuer heading counts.
REFINE_FACTORS = (2, 4)
REFINE_HEADINGS = (16, 32, 64)
#: One kernel batch of the main runs and the whole-run refinements (every batch padded to it, so each
#: configuration compiles once), and of the single-trajectory reruns.
BATCH = 1024
RERUN_BATCH = 64

#: What verify writes into its directory (plus PICTURE_GLOB).
OUTPUTS = ("report.md", "verify.json", "escapes.csv")
PICTURE_GLOB = "counterexample-*.png"
ESCAPE_CSV_COLUMNS = ("map", "ratio", "evader", "seed", "index", "escape_step", "escape_time", "kind", "cause",
                      "region", "in_s_before", "slack_before", "counterexample", "evader_outside_w",
                      "exact_surveillance", "outside_by", "E_x", "E_y", "P_x", "P_y")


def exact_batch(m: int) -> int:
    """The batch of an exact-geodesic rerun of m trajectories: the least power of two ≥ m, at most
    RERUN_BATCH. An exact step costs N·E segment tests a trajectory, so padding 2 reruns to 64 cost
    32× their work (office128's two exact reruns did not finish in 30 minutes that way)."""
    return min(RERUN_BATCH, 1 << max(0, int(m) - 1).bit_length())


@dataclass(frozen=True)
class VerifyPlan:
    """What a verify run does (every field is recorded in verify.json).

    ``ratios`` Vp/Ve (Ve = 1; empty: :func:`default_ratios`); ``evaders``; ``n`` trajectories per
    (ratio, evader) with ``steps`` of ``dt``, pursuer headings ``n_headings``, ``seed``; the refinement:
    ``refine_n`` trajectories per point rerun as a whole at Δt/``f`` for f in ``factors``, and per point
    the counterexamples plus up to ``sample`` other escapes (the lowest indices) rerun alone at those
    steps and with each of ``headings`` pursuer headings; ``exact``: also rerun with exact geodesics the
    counterexamples (at Δt) and up to ``sample`` escapes of each finest whole run (at its step); ``draw``: at most this many counterexample pictures; ``batch``: the kernel batch."""

    ratios: tuple[float, ...] = ()
    evaders: tuple[str, ...] = DEFAULT_EVADERS
    n: int = 10000
    steps: int = default("steps")
    dt: float = default("dt")
    seed: int = default("seed")
    n_headings: int = default("n_headings")
    refine_n: int = 1000
    sample: int = 50
    factors: tuple[int, ...] = REFINE_FACTORS
    headings: tuple[int, ...] = REFINE_HEADINGS
    exact: bool = True
    draw: int = 12
    batch: int = BATCH

    def validate(self) -> None:
        if self.n < 1 or self.steps < 1 or not (self.dt > 0 and math.isfinite(self.dt)):
            raise PeJaxError(f"verify needs n ≥ 1, steps ≥ 1 and dt > 0 (got {self.n}, {self.steps}, {self.dt})")
        if any(not (r > 0 and math.isfinite(r)) for r in self.ratios):
            raise PeJaxError(f"--ratios must be positive numbers, got {list(self.ratios)}")
        if not self.evaders:
            raise PeJaxError("verify needs at least one evader")
        if self.refine_n < 0 or self.sample < 0 or self.draw < 0 or self.batch < 1:
            raise PeJaxError("--refine-n, --refine-sample and --draw must be ≥ 0")
        if any(f < 1 for f in self.factors) or any(k < 1 for k in self.headings) or self.n_headings < 1:
            raise PeJaxError("refinement factors and heading counts must be ≥ 1")

    def spec(self, ratio: float, evader: str) -> RunSpec:
        """The RunSpec of one point: the evader against the guarded S-set pursuer from guarded starts."""
        return RunSpec(vp=float(ratio), ve=1.0, dt=self.dt, steps=self.steps, n=self.n, seed=self.seed,
                       evader=evader, pursuer="s_set", n_headings=self.n_headings, starts="guarded", guard="eq31")


def refined(spec: RunSpec, factor: int) -> RunSpec:
    """``spec`` at Δt/factor over the same horizon (steps × factor). The random walk's heading noise
    per step is scaled by 1/√factor, so its heading diffuses at the same rate per unit time."""
    return spec.replace(dt=spec.dt / factor, steps=spec.steps * factor, turn_sigma=spec.turn_sigma / math.sqrt(factor))


def default_ratios(geom: MapGeometry) -> tuple[tuple[float, ...], float | None]:
    """(ratios, critical ratio): the critical ratio + :data:`CRITICAL_OFFSET` (left out when the map
    has none below the bisection's upper bound), then :data:`FIXED_RATIOS`; rounded, duplicates
    dropped, in increasing order."""
    cr = critical_ratio(geom).ratio
    ratios = ([round(cr + CRITICAL_OFFSET, 6)] if cr is not None else []) + list(FIXED_RATIOS)
    return tuple(sorted(set(ratios))), cr


# ----------------------------------------------------------------------------------------------
# classification of one run's results (the columns of pe_jax.simulate.run)


def counterexample_mask(results: dict) -> np.ndarray:
    """The escapes the guarantee rules out: escaped, the step before in the guarded S set
    (``in_s_before_escape``) and its slack ≥ 0 (``slack_before_escape``; NaN: no escape). → (n,) bool"""
    esc = np.asarray(results["escaped"], dtype=bool)
    ins = np.asarray(results["in_s_before_escape"], dtype=bool)
    slack = np.asarray(results["slack_before_escape"], dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return esc & ins & (slack >= 0)


def _share(k: int, n: int) -> dict:
    lo, hi = wilson_interval(k, n)
    return {"count": int(k), "rate": k / n if n else None, "ci_low": lo, "ci_high": hi}


def tally(results: dict, extra: dict | None = None) -> dict:
    """Counts with Wilson 95 % intervals: escapes, by kind, by the first S-empty cause of the escaped,
    S-empty trajectories by cause, escapes right after a step in S, counterexamples; ``extra``: more
    per-trajectory bool columns (e.g. the evader outside W) counted among the escapes."""
    n = len(results["escaped"])
    esc = np.asarray(results["escaped"], dtype=bool)
    kind = np.asarray(results["escape_kind"]).astype(str)
    cause = np.asarray(results["first_s_empty_cause"]).astype(str)
    ce = counterexample_mask(results)
    out = {
        "n": n,
        "escaped": _share(int(esc.sum()), n),
        "by_kind": {k: _share(int((esc & (kind == k)).sum()), n) for k in ESCAPE_KINDS},
        "by_cause": {c: _share(int((esc & (cause == c)).sum()), n) for c in (*S_EMPTY_CAUSES, "")},
        "s_empty_by_cause": {c: int((cause == c).sum()) for c in S_EMPTY_CAUSES},
        "start_guarded": int(np.asarray(results["start_guarded"]).sum()),
        "in_s_before_escape": int((esc & np.asarray(results["in_s_before_escape"], dtype=bool)).sum()),
        "counterexamples": _share(int(ce.sum()), n),
        "interval": "Wilson score, 95 %",
    }
    artefact = np.zeros(n, bool)
    for name, col in (extra or {}).items():
        col = np.asarray(col, dtype=bool)
        out[name] = int((esc & col).sum())
        out[f"counterexamples_{name}"] = int((ce & col).sum())
        artefact |= col
    out["counterexamples_real"] = int((ce & ~artefact).sum())
    return out


def escape_checks(geom: MapGeometry, results: dict) -> dict[str, np.ndarray]:
    """Ground truth for every escape, in float64 with precompute's exact geometry: ``evader_outside_w``
    (the escape point E_n lies outside W by more than the kernel's tolerance: the kernel let the evader
    through a wall) and ``exact_surveillance`` (surveillance holds at (E_n, P_n) after all: the kernel's
    escape is a rounding artefact). False where there is no escape. → two (n,) bool arrays"""
    return {k: v for k, v in _ground_truth(geom, results).items() if k != "outside_by"}


def _ground_truth(geom: MapGeometry, results: dict) -> dict[str, np.ndarray]:
    """:func:`escape_checks` and ``outside_by``, the escape point's distance outside W (0 inside)."""
    esc = np.asarray(results["escaped"], dtype=bool)
    n = len(esc)
    outside = np.zeros(n, bool)
    holds = np.zeros(n, bool)
    by = np.zeros(n)
    idx = np.flatnonzero(esc)
    if len(idx):
        E = np.stack([results["E_x"][idx], results["E_y"][idx]], -1).astype(np.float64)
        P = np.stack([results["P_x"][idx], results["P_y"][idx]], -1).astype(np.float64)
        by[idx], outside[idx] = outside_w(geom.spec, E, x64=np.asarray(results["E_x"]).dtype == np.float64)
        holds[idx] = geom.surveillance_holds_many(E, P)
    return {"evader_outside_w": outside, "exact_surveillance": holds, "outside_by": by}


def outside_w(mspec, pts, x64: bool) -> tuple[np.ndarray, np.ndarray]:
    """Each point's distance outside W (0 inside) and whether it exceeds the kernel's tolerance of
    that float width: within it is rounding (a float32 point on a wall is up to an ulp off it).
    (m, 2) → (m,), (m,) bool"""
    by = shapely.distance(mspec.polygon, shapely.points(np.asarray(pts, dtype=np.float64)))
    return by, by > kernel_tolerance(mspec.tol.scale, x64=x64)


def escape_rows(map_name: str, ratio: float, evader: str, spec: RunSpec, results: dict,
                checks: dict[str, np.ndarray]) -> list[dict]:
    """One row per escape (:data:`ESCAPE_CSV_COLUMNS`; ``checks``: :func:`escape_checks`, and
    ``outside_by`` if it has it)."""
    ce = counterexample_mask(results)
    rows = []
    for i in np.flatnonzero(np.asarray(results["escaped"], dtype=bool)):
        step = int(results["escape_step"][i])
        rows.append({
            "map": map_name, "ratio": float(ratio), "evader": evader, "seed": spec.seed, "index": int(i),
            "escape_step": step, "escape_time": step * spec.dt, "kind": str(results["escape_kind"][i]),
            "cause": str(results["first_s_empty_cause"][i]), "region": int(results["escape_region"][i]),
            "in_s_before": bool(results["in_s_before_escape"][i]),
            "slack_before": float(results["slack_before_escape"][i]), "counterexample": bool(ce[i]),
            "evader_outside_w": bool(checks["evader_outside_w"][i]),
            "exact_surveillance": bool(checks["exact_surveillance"][i]),
            "outside_by": float(checks["outside_by"][i]) if "outside_by" in checks else None,
            "E_x": float(results["E_x"][i]), "E_y": float(results["E_y"][i]),
            "P_x": float(results["P_x"][i]), "P_y": float(results["P_y"][i]),
        })
    return rows


def field_error_bound(tensors, ratio: float) -> float:
    """The field mode's bound on the guard slack's error, √2·h·(1 + Vp/Ve) (docs/step.md)."""
    h = float(np.asarray(tensors.field_frame)[2]) if np.asarray(tensors.field_frame).size else 0.0
    return math.sqrt(2.0) * h * (1.0 + ratio)


def diagnose(row: dict, bound: float) -> str:
    """What a counterexample row is, as far as ground truth tells: the evader left W (a kernel move
    fault, not the method), the kernel's escape is not one in exact geometry, there is no escape
    region, the exact last steps (:func:`exact_last_steps`, where the row has them) say where the
    kernel and exact geometry part, or the slack is within the field's error bound; "" if none of
    these."""
    if row["evader_outside_w"]:
        by = row.get("outside_by")
        return "evader outside W" + (f" by {by:.2g}" if by else "") + " (the kernel moved it through a wall)"
    if row["exact_surveillance"]:
        return "surveillance holds in exact geometry (a float artefact of the kernel's region test)"
    if row["region"] < 0:
        return "no escape region"
    ex = row.get("exact_steps")
    if ex:
        moves = (f"; the kernel's candidates differ from exact geometry's by up to {ex['candidates_differ_by']:.2g}"
                 if ex["candidates_differ_by"] > ex["tol"] else "")
        if ex["score_before"] < -ex["tol"]:
            return f"not in S in exact geometry the step before (exact slack {ex['score_before']:.3g}){moves}"
        if not ex["s_empty_at_escape"]:
            return (f"exact geometry's S set is not empty at the escape step (best score "
                    f"{ex['best_score_at_escape']:.3g}): the kernel's step lost the evader{moves}")
        return (f"in S in exact geometry the step before (slack {ex['score_before']:.3g}) and its S set empty at "
                f"the escape step: a counterexample of the discrete step{moves}")
    if row["slack_before"] < bound:
        return f"slack below the field's error bound {bound:.3g}"
    return ""


def exact_last_steps(geom: MapGeometry, tensors, spec: RunSpec, index: int, omega=None) -> dict | None:
    """The last two steps of escaped trajectory ``index`` judged in exact geometry
    (:class:`sims.reference.Reference`, float64, exact geodesics) from the kernel's own states (a
    rerun with a trace every step): the exact score of the point the kernel moved to the step before
    the escape (``score_before``), whether exact geometry's S set (S_g with the guard) from there is
    empty at the escape step (``s_empty_at_escape``, ``best_score_at_escape``: the largest score of
    a candidate with region_ok), and how far the kernel's candidates at that step are from exact
    geometry's (``candidates_differ_by``: a move the kernel made shorter or longer). A few S-set
    evaluations instead of an exact rerun of the whole trajectory. None if it did not escape after
    step 1."""
    import jax

    import pe_jax.kernel as K
    from pe_jax.simulate import kernel_setup, run
    from sims.reference import Reference

    traces: dict = {}
    res = run(geom, tensors, spec.replace(trace_stride=1), lo=int(index), hi=int(index) + 1, traces=traces)
    s = int(res["escape_step"][0])
    if s < 2:
        return None
    E = np.stack([traces["E_x"][0], traces["E_y"][0]], -1).astype(np.float64)  # row k: the state after step k
    P = np.stack([traces["P_x"][0], traces["P_y"][0]], -1).astype(np.float64)
    omega = compute_omega(geom, spec.ratio) if omega is None else omega
    ref = Reference(geom, omega, spec.replace(geodesic="exact"))
    before = ref.s_set(E[s - 1], P[s - 2])
    chosen = int(np.linalg.norm(before.candidates - P[s - 1], axis=1).argmin())
    at = ref.s_set(E[s], P[s - 1])
    t, cfg, prm, dtype = kernel_setup(geom, tensors, spec)
    kernel_cands = np.asarray(jax.jit(K.candidates, static_argnums=0)(cfg, prm, t, P[s - 1].astype(dtype)))
    return {"step": s, "score_before": float(before.score[chosen]),
            "moved_to_differs_by": float(np.linalg.norm(before.candidates[chosen] - P[s - 1])),
            "s_empty_at_escape": bool(at.s_empty),
            "best_score_at_escape": float(np.max(np.where(at.region_ok, at.score, -np.inf))),
            "candidates_differ_by": float(np.abs(at.candidates - kernel_cands).max()),
            "tol": float(prm.tol)}


# ----------------------------------------------------------------------------------------------
# running: the main runs, reruns of chosen trajectories


class Reporter:
    """Where verify says what it does (the default says nothing). ``point(text, i, total)`` starts
    point i of total; ``run(text, total)`` starts a kernel run of ``total`` trajectories and
    ``advance(done)`` counts them; ``note(text)`` is a stage without a count."""

    def point(self, text: str, i: int, total: int) -> None:
        pass

    def run(self, text: str, total: int) -> None:
        pass

    def advance(self, done: int) -> None:
        pass

    def note(self, text: str) -> None:
        pass


def run_point(geom: MapGeometry, tensors, spec: RunSpec, batch: int = BATCH, reporter: Reporter | None = None) -> dict:
    """All ``spec.n`` trajectories (:func:`pe_jax.simulate.run`, every batch padded to ``batch`` so
    the configuration compiles once)."""
    from pe_jax.simulate import run

    rep = reporter or Reporter()
    rep.run(f"Vp/Ve = {spec.ratio:g}, {spec.evader}", spec.n)
    b = min(batch, spec.n)
    return run(geom, tensors, spec, chunk=b, pad_to=b, on_progress=lambda done, total: rep.advance(done))


def starts_of(geom: MapGeometry, tensors, spec: RunSpec, indices) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(E0, P0, heading0) of trajectories ``indices`` of ``spec``'s run, exactly as
    :func:`pe_jax.simulate.run` draws them (block by block). → (m, 2), (m, 2), (m,)"""
    from pe_jax.simulate import START_BLOCK, kernel_setup, run_starts

    idx = np.asarray(indices, dtype=np.int64)
    E0, P0, h0 = np.empty((len(idx), 2)), np.empty((len(idx), 2)), np.empty(len(idx))
    if not len(idx):
        return E0, P0, h0
    kernel = kernel_setup(geom, tensors, spec)
    for b in np.unique(idx // START_BLOCK):
        sel = np.flatnonzero(idx // START_BLOCK == b)
        lo, hi = int(idx[sel].min()), int(idx[sel].max()) + 1
        e, p, h = run_starts(geom, spec, lo, hi, kernel=kernel)
        E0[sel], P0[sel], h0[sel] = e[idx[sel] - lo], p[idx[sel] - lo], h[idx[sel] - lo]
    return E0, P0, h0


def rerun(geom: MapGeometry, tensors, spec: RunSpec, indices, starts, batch: int = RERUN_BATCH,
          reporter: Reporter | None = None) -> dict:
    """Trajectories ``indices`` of ``spec``'s run from the given ``starts`` (E0, P0, heading0), each
    with the key :func:`pe_jax.simulate.run` gives that index (``fold_in(key(seed), index)``): with
    ``spec`` and the run's own starts, row k equals ``run(geom, tensors, spec, lo=i, hi=i+1)`` for
    i = indices[k]. With a refined ``spec`` (another Δt or K, exact geodesics) it is the same seed,
    index and start under other settings. Batches of ``batch`` (the last one padded). → the
    RESULT_COLUMNS of run, one row per index."""
    import jax

    import pe_jax.kernel as K
    from pe_jax.simulate import CODED_COLUMNS, RESULT_COLUMNS, kernel_setup

    spec.validate()
    idx = np.asarray(indices, dtype=np.int64)
    if not len(idx):
        return {c: np.empty(0) for c in RESULT_COLUMNS}
    E0, P0, h0 = (np.asarray(x, dtype=np.float64) for x in starts)
    t, cfg, prm, dtype = kernel_setup(geom, tensors, spec)
    base = jax.random.key(spec.seed)
    fold = jax.jit(jax.vmap(lambda i: jax.random.fold_in(base, i)))
    out: dict[str, list] = {c: [] for c in RESULT_COLUMNS}
    rep = reporter or Reporter()
    for start in range(0, len(idx), batch):
        j = np.arange(start, min(start + batch, len(idx)))
        m = len(j)
        jj = np.concatenate([j, np.full(batch - m, j[-1])])  # one shape per configuration: one compile
        keys = fold(idx[jj])
        s0 = K.initial_state(E0[jj].astype(dtype), P0[jj].astype(dtype), h0[jj].astype(dtype))
        final, _ = K.simulate_batch(cfg, prm, t, s0, keys)
        final = jax.tree_util.tree_map(lambda x, m=m: np.asarray(x)[:m], jax.device_get(final))
        for c in ("escaped", "escape_step", "los_lost_step", "first_s_empty_step", "s_empty_steps", "min_slack",
                  "start_in_s", "start_guarded", "escape_region", "in_s_before_escape", "slack_before_escape"):
            out[c].append(getattr(final, c))
        for c, names in CODED_COLUMNS.items():
            out[c].append(np.array(("",) + names)[getattr(final, c)])
        for c, k in (("E_x", 0), ("E_y", 1)):
            out[c].append(final.E[:, k])
        for c, k in (("P_x", 0), ("P_y", 1)):
            out[c].append(final.P[:, k])
        for c, arr in (("E0_x", E0[j, 0]), ("E0_y", E0[j, 1]), ("P0_x", P0[j, 0]), ("P0_y", P0[j, 1])):
            out[c].append(arr)
        rep.advance(int(j[-1]) + 1)
    return {c: np.concatenate(v) for c, v in out.items()}


def variants(spec: RunSpec, plan: VerifyPlan) -> dict[str, RunSpec]:
    """The refined settings a trajectory is rerun with, by name: "dt/f" for each factor, "K=k" for
    each heading count (the run's own K is the run itself and is not rerun)."""
    out = {f"dt/{f}": refined(spec, f) for f in plan.factors if f != 1}
    out.update({f"K={k}": spec.replace(n_headings=k) for k in plan.headings})
    return out


def _outcome(geom: MapGeometry, res: dict, k: int, spec: RunSpec) -> dict:
    ce = counterexample_mask(res)
    checks = escape_checks(geom, {c: res[c][k:k + 1] for c in ("escaped", "E_x", "E_y", "P_x", "P_y")})
    esc = bool(res["escaped"][k])
    return {"escaped": esc, "counterexample": bool(ce[k]),
            "escape_time": float(res["escape_step"][k] * spec.dt) if esc else None,
            "kind": str(res["escape_kind"][k]), "cause": str(res["first_s_empty_cause"][k]),
            "slack_before": float(res["slack_before_escape"][k]) if esc else None,
            "start_guarded": bool(res["start_guarded"][k]),
            "evader_outside_w": bool(checks["evader_outside_w"][0]),
            "exact_surveillance": bool(checks["exact_surveillance"][0]),
            "real_counterexample": bool(ce[k] and not (checks["evader_outside_w"][0] or checks["exact_surveillance"][0]))}


def refine_trajectories(geom: MapGeometry, tensors, spec: RunSpec, plan: VerifyPlan, results: dict,
                        indices, with_exact, reporter: Reporter | None = None) -> dict[int, dict]:
    """Rerun trajectories ``indices`` of ``spec``'s run (same seed, index and start) with each of
    :func:`variants` and, where ``with_exact`` (a bool per index), with exact geodesics.
    → index → {variant name → outcome (escaped, counterexample, escape time, kind, cause, slack)}; the
    run's own outcome is under "run", the run's K under its "K=k"."""
    idx = np.asarray(indices, dtype=np.int64)
    if not len(idx):
        return {}
    rep = reporter or Reporter()
    starts = starts_of(geom, tensors, spec, idx)
    found = {int(i): {"run": _outcome(geom, results, int(i), spec)} for i in idx}
    for name, vs in variants(spec, plan).items():
        if vs.n_headings == spec.n_headings and vs.dt == spec.dt:
            for i in idx:
                found[int(i)][name] = found[int(i)]["run"]
            continue
        rep.run(f"Vp/Ve = {spec.ratio:g}, {spec.evader}: {len(idx)} trajectories at {name}", len(idx))
        res = rerun(geom, tensors, vs, idx, starts, reporter=rep)
        for k, i in enumerate(idx):
            found[int(i)][name] = _outcome(geom, res, k, vs)
    ex = idx[np.asarray(with_exact, dtype=bool)]
    if len(ex):
        vs = spec.replace(geodesic="exact")
        rep.run(f"Vp/Ve = {spec.ratio:g}, {spec.evader}: {len(ex)} counterexamples with exact geodesics", len(ex))
        res = rerun(geom, tensors, vs, ex, tuple(s[np.isin(idx, ex)] for s in starts), batch=exact_batch(len(ex)),
                    reporter=rep)
        for k, i in enumerate(ex):
            found[int(i)]["exact"] = _outcome(geom, res, k, vs)
    return found


def whole_run_refinement(geom: MapGeometry, tensors, spec: RunSpec, plan: VerifyPlan, results: dict,
                         reporter: Reporter | None = None) -> dict:
    """The first ``plan.refine_n`` trajectories of the point at Δt and at Δt/f for each factor (same
    seeds and starts): name → :func:`tally` with the evader-outside-W count. The Δt entry is the main
    run's own first rows."""
    m = min(plan.refine_n, spec.n)
    if m < 1:
        return {}
    rep = reporter or Reporter()
    first = {c: v[:m] for c, v in results.items()}
    out = {"dt": tally(first, escape_checks(geom, first))}
    starts = None
    for f in plan.factors:
        if f == 1:
            continue
        if starts is None:
            starts = (np.stack([results["E0_x"][:m], results["E0_y"][:m]], -1),
                      np.stack([results["P0_x"][:m], results["P0_y"][:m]], -1),
                      starts_of(geom, tensors, spec, np.arange(m))[2])
        vs = refined(spec, f)
        rep.run(f"Vp/Ve = {spec.ratio:g}, {spec.evader}: {m} trajectories at Δt/{f}", m)
        # batches of plan.batch, or fewer trajectories in one batch of a multiple of RERUN_BATCH (the
        # single-trajectory reruns' shape when m ≤ RERUN_BATCH: one compile for both)
        b = min(plan.batch, -(-m // RERUN_BATCH) * RERUN_BATCH)
        res = rerun(geom, tensors, vs, np.arange(m), starts, batch=b, reporter=rep)
        out[f"dt/{f}"] = tally(res, escape_checks(geom, res))
        if plan.exact and f == max(plan.factors):
            out[f"dt/{f} exact"] = _exact_check(geom, tensors, vs, plan, res, starts, rep)
    return out


def _exact_check(geom: MapGeometry, tensors, spec: RunSpec, plan: VerifyPlan, res: dict, starts, rep: Reporter) -> dict:
    """The escapes of a (refined) whole run, up to ``plan.sample`` of them (lowest indices), rerun with
    exact geodesics at the same step: whether they are escapes of the method or of the distance
    field's resolution (the field's error, ≤ √2·h, stays while the pursuer's step vp·Δt shrinks)."""
    idx = np.flatnonzero(np.asarray(res["escaped"], dtype=bool))[: plan.sample]
    if not len(idx):
        return {"rerun": 0, "still_escape": 0, "counterexamples": 0, "indices": []}
    vs = spec.replace(geodesic="exact")
    rep.run(f"Vp/Ve = {spec.ratio:g}, {spec.evader}: {len(idx)} escapes at Δt = {spec.dt:g} with exact geodesics", len(idx))
    ex = rerun(geom, tensors, vs, idx, tuple(np.asarray(s)[idx] for s in starts), batch=exact_batch(len(idx)),
               reporter=rep)
    return {"rerun": len(idx), "still_escape": int(ex["escaped"].sum()),
            "counterexamples": int(counterexample_mask(ex).sum()), "indices": idx.tolist(),
            "escaped": np.asarray(ex["escaped"], dtype=bool).tolist()}


# ----------------------------------------------------------------------------------------------
# pictures


def draw_counterexample(geom: MapGeometry, tensors, spec: RunSpec, index: int, out_path: str | Path,
                        note: str = "") -> Path:
    """Rerun trajectory ``index`` of ``spec``'s run alone with a trace every step
    (``run(lo=index, hi=index+1)``) and draw it: the partition (regions numbered), both paths from
    their starts, the escape point, the escape region and the pursuer's regions at the escape (and,
    lightly, the regions those see), with a zoomed inset around the escape. → the PNG's path"""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    from matplotlib.patches import Polygon as MplPolygon

    from pe_jax.simulate import run
    from sims.draw import DPI, STYLE, _save, add_legend, figure_size, plot_map

    traced = spec.replace(trace_stride=1)
    traces: dict = {}
    res = run(geom, tensors, traced, lo=int(index), hi=int(index) + 1, traces=traces)
    step = int(res["escape_step"][0])
    E = np.stack([traces["E_x"][0], traces["E_y"][0]], -1)  # the trace begins with the start (step 0)
    P = np.stack([traces["P_x"][0], traces["P_y"][0]], -1)
    last = step if step >= 0 else spec.steps
    E, P = E[: last + 1].astype(np.float64), P[: last + 1].astype(np.float64)
    tol = geom.spec.tol.inside_growth
    p_regions = [int(r) for r in geom.regions_containing(P[-1:])[0]]
    e_regions = [int(r) for r in geom.regions_containing(E[-1:])[0]]
    seen = sorted({int(j) for r in p_regions for j in np.flatnonzero(geom.mvg_mat[r])} - set(p_regions))
    esc_region = int(res["escape_region"][0])

    w, h = figure_size(geom)
    scale = min(1.0, 9.0 / w)
    fig = Figure(figsize=(w * scale + 4.2, h * scale + 1.6), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    ax, zoom = fig.subplots(1, 2, width_ratios=[w * scale, 4.0])
    colours = {"escape": "#e08214", "pursuer": "#6f8fdc", "seen": "#d9e4f7"}

    def layers(a, labels: bool):
        plot_map(a, geom, labels=labels, scenarios=False, legend=False, title=False)
        for j in seen:
            a.add_patch(MplPolygon(np.asarray(geom.regions[j].exterior.coords), facecolor=colours["seen"],
                                   edgecolor="none", alpha=0.8, zorder=1))
        for j in p_regions:
            a.add_patch(MplPolygon(np.asarray(geom.regions[j].exterior.coords), facecolor=colours["pursuer"],
                                   edgecolor="none", alpha=0.55, zorder=1.1))
        if esc_region >= 0:
            a.add_patch(MplPolygon(np.asarray(geom.regions[esc_region].exterior.coords), facecolor=colours["escape"],
                                   edgecolor="#b35806", lw=1.2, alpha=0.6, zorder=1.2))
        for path, colour in ((E, STYLE["evader"]), (P, STYLE["pursuer"])):
            a.plot(path[:, 0], path[:, 1], "-", color=colour, lw=1.4, alpha=0.9, zorder=13)
            a.plot(path[:1, 0], path[:1, 1], "o", ms=7, mfc="white", mec=colour, mew=1.6, zorder=13.5)
            a.plot(path[-1:, 0], path[-1:, 1], "o", ms=7, color=colour, mec="white", mew=0.8, zorder=14)
        a.plot(E[-1:, 0], E[-1:, 1], "*", ms=16, color="#ffd92f", mec="black", mew=0.9, zorder=15)
        a.plot([E[-1, 0], P[-1, 0]], [E[-1, 1], P[-1, 1]], ":", color="black", lw=1.0, zorder=12)

    layers(ax, labels=True)
    layers(zoom, labels=False)
    # the inset: the last steps around the escape point
    k0 = max(0, len(E) - 12)
    pts = np.vstack([E[k0:], P[-1:]])
    c = E[-1]
    r = max(float(np.abs(pts - c).max()) * 1.25, 4 * spec.vp * spec.dt, 20 * tol)
    zoom.set_xlim(c[0] - r, c[0] + r)
    zoom.set_ylim(c[1] - r, c[1] + r)
    for path, colour in ((E, STYLE["evader"]), (P, STYLE["pursuer"])):
        zoom.plot(path[k0:, 0], path[k0:, 1], ".", color=colour, ms=5, zorder=13.2)
    zoom.set_title(f"around the escape (last {len(E) - 1 - k0} steps, dots every step)", fontsize=8)

    kind = str(res["escape_kind"][0]) or "none"
    cause = str(res["first_s_empty_cause"][0]) or "none"
    slack = float(res["slack_before_escape"][0])
    ax.set_title(f"{geom.spec.name}: {spec.evader} vs guarded S-set pursuer, Vp/Ve = {spec.ratio:g}, Δt = {spec.dt:g}, "
                 f"K = {spec.n_headings}; seed {spec.seed}, trajectory {index}\n"
                 f"escape at step {step} (t = {step * spec.dt:.3g}): {kind}, first S-empty cause {cause}, "
                 f"in S before: {bool(res['in_s_before_escape'][0])}, slack before {slack:.3g}; "
                 f"escape region {esc_region if esc_region >= 0 else 'none'}, E in {e_regions or 'no region'}, "
                 f"P in {p_regions}" + (f"\n{note}" if note else ""), fontsize=9)
    handles = [
        Line2D([], [], color=STYLE["evader"], lw=1.4, marker="o", ms=6, label="evader path (hollow: start)"),
        Line2D([], [], color=STYLE["pursuer"], lw=1.4, marker="o", ms=6, label="pursuer path (hollow: start)"),
        Line2D([], [], ls="", marker="*", ms=12, color="#ffd92f", mec="black", label="escape point E_n"),
        Patch(facecolor=colours["escape"], edgecolor="#b35806", alpha=0.6, label=f"escape region {esc_region}"
              if esc_region >= 0 else "escape region: none"),
        Patch(facecolor=colours["pursuer"], alpha=0.55, label=f"pursuer's regions at the escape {p_regions}"),
        Patch(facecolor=colours["seen"], alpha=0.8, label="regions those see (MVG)"),
        Line2D([], [], color=STYLE["region_edge"], lw=0.8, label="partition (regions numbered)"),
        Line2D([], [], marker="o", ls="", color=STYLE["reflex"], ms=4.5, label="reflex vertices"),
    ]
    add_legend(ax, handles, ncol=3)
    return _save(fig, out_path)


def picture_name(ratio: float, evader: str, index: int) -> str:
    return f"counterexample-r{ratio:g}-{evader}-{index}.png"


# ----------------------------------------------------------------------------------------------
# the whole verification of one map


@dataclass
class PointResult:
    ratio: float
    evader: str
    spec: RunSpec
    tally: dict
    rows: list[dict]
    refinement: dict[int, dict] = field(default_factory=dict)
    whole: dict = field(default_factory=dict)
    sampled: list[int] = field(default_factory=list)
    seconds: float = 0.0
    resumed: bool = False  # read back from a checkpoint of an interrupted run


def existing_outputs(out_dir: str | Path) -> list[Path]:
    """verify's files already in ``out_dir`` (the outputs, the pictures, the checkpoint folder)."""
    out = Path(out_dir)
    return ([out / f for f in OUTPUTS if (out / f).exists()] + sorted(out.glob(PICTURE_GLOB))
            + ([out / CHECKPOINTS] if (out / CHECKPOINTS).exists() else []))


#: Finished points are kept here (one JSON each) until the outputs are written, so an interrupted
#: run resumes (``resume=True``) where it stopped.
CHECKPOINTS = ".checkpoints"


def _checkpoint_key(geom: MapGeometry, plan: VerifyPlan) -> str:
    import hashlib

    import jax

    what = {"map_sha256": geom.spec.sha256, "plan": dataclasses.asdict(plan), "version": pe_jax.__version__,
            "x64": bool(jax.config.jax_enable_x64)}
    return hashlib.sha256(json.dumps(what, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _save_point(folder: Path, key: str, pt: PointResult) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    data = {"key": key, "ratio": pt.ratio, "evader": pt.evader, "spec": pt.spec.as_dict(), "tally": pt.tally,
            "rows": pt.rows, "refinement": {str(i): v for i, v in pt.refinement.items()}, "whole": pt.whole,
            "sampled": pt.sampled, "seconds": pt.seconds}
    path = folder / f"point-{pt.ratio:g}-{pt.evader}.json"
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, default=_json_default))
    tmp.replace(path)


def _load_point(folder: Path, key: str, ratio: float, evader: str):
    path = folder / f"point-{ratio:g}-{evader}.json"
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if d.get("key") != key:
        return None
    spec = d["spec"]
    spec["waypoints"] = tuple(tuple(w) for w in spec.get("waypoints") or ())
    pt = PointResult(d["ratio"], d["evader"], RunSpec(**spec), d["tally"], d["rows"],
                     {int(i): v for i, v in d["refinement"].items()}, d["whole"], d["sampled"], d["seconds"], True)
    return pt


def verify_map(map_ref: str, out_dir: str | Path, plan: VerifyPlan | None = None, *, force: bool = False,
               resume: bool = False, reporter: Reporter | None = None) -> dict:
    """Verify the guarantee on one map (module docstring) and write the outputs into ``out_dir``;
    returns what verify.json holds. Refuses (PeJaxError) when ``out_dir`` holds verify's outputs
    unless ``force`` (which deletes the old pictures and checkpoints first) or ``resume`` (an
    interrupted run's finished points, kept in ``out_dir/.checkpoints``, are reused when the map, the
    plan and the version are the same; other points are computed)."""
    import shutil

    from pe_jax.simulate import cached_tensors

    plan = plan or VerifyPlan()
    plan.validate()
    out = Path(out_dir)
    present = existing_outputs(out)
    if present and not (force or resume):
        raise PeJaxError(f"{present[0]} exists; pass --force to overwrite it (or --resume to go on)")
    if force and not resume and (out / CHECKPOINTS).exists():
        shutil.rmtree(out / CHECKPOINTS)
    rep = reporter or Reporter()
    t0 = time.perf_counter()
    spec_map = resolve_map(map_ref)
    rep.note(f"{spec_map.name}: geometry")
    geom = cached_geometry(spec_map)
    rep.note(f"{spec_map.name}: critical ratio")
    ratios_default, cr = default_ratios(geom)
    ratios = tuple(dict.fromkeys(float(r) for r in plan.ratios)) if plan.ratios else ratios_default
    plan = dataclasses.replace(plan, ratios=ratios)
    key = _checkpoint_key(geom, plan)
    folder = out / CHECKPOINTS
    points: list[PointResult] = []
    tensors_meta = {}
    bounds = {}
    total = len(ratios) * len(plan.evaders)
    for ratio in ratios:
        rep.note(f"Vp/Ve = {ratio:g}: map tensors (cached after the first run)")
        tensors, meta = cached_tensors(geom, ratio, 1.0)
        tensors_meta[f"{ratio:g}"] = {**meta, "field_spacing": float(np.asarray(tensors.field_frame)[2])}
        bounds[f"{ratio:g}"] = field_error_bound(tensors, ratio)
        for evader in plan.evaders:
            tp = time.perf_counter()
            rep.point(f"Vp/Ve = {ratio:g}, {evader}", len(points), total)
            done = _load_point(folder, key, ratio, evader) if resume else None
            if done is not None:
                rep.note(f"Vp/Ve = {ratio:g}, {evader}: finished in an earlier run (checkpoint)")
                points.append(done)
                continue
            spec = plan.spec(ratio, evader)
            res = run_point(geom, tensors, spec, plan.batch, rep)
            truth = _ground_truth(geom, res)
            checks = {k: truth[k] for k in ("evader_outside_w", "exact_surveillance")}
            rows = escape_rows(spec_map.name, ratio, evader, spec, res, truth)
            bound = bounds[f"{ratio:g}"]
            judged = [r for r in rows if r["counterexample"] and not (r["evader_outside_w"] or r["exact_surveillance"])]
            if judged:
                rep.note(f"Vp/Ve = {ratio:g}, {evader}: the last steps of {min(len(judged), plan.sample)} "
                         "counterexamples in exact geometry")
                omega = compute_omega(geom, ratio)
                for r in judged[: plan.sample]:
                    r["exact_steps"] = exact_last_steps(geom, tensors, spec, r["index"], omega)
            for r in rows:
                r["diagnosis"] = diagnose(r, bound) if r["counterexample"] else ""
            ce_idx = [r["index"] for r in rows if r["counterexample"]]
            sampled = [r["index"] for r in rows if not r["counterexample"]][: plan.sample]
            pick = sorted(set(ce_idx) | set(sampled))
            refinement = refine_trajectories(geom, tensors, spec, plan, res, pick,
                                             [plan.exact and i in set(ce_idx) for i in pick], rep)
            whole = whole_run_refinement(geom, tensors, spec, plan, res, rep)
            points.append(PointResult(ratio, evader, spec, tally(res, checks), rows, refinement, whole, sampled,
                                      time.perf_counter() - tp))
            _save_point(folder, key, points[-1])
    # pictures: the first `draw` counterexamples, those that are no kernel artefact first (then by
    # ratio, evader, index)
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob(PICTURE_GLOB):  # --force: no stale picture stays beside the new report
        old.unlink()
    order = sorted((bool(r["evader_outside_w"] or r["exact_surveillance"]), k, j) for k, pt in enumerate(points)
                   for j, r in enumerate(pt.rows) if r["counterexample"])
    for drawn, (_, k, j) in enumerate(order[: plan.draw]):
        pt, r = points[k], points[k].rows[j]
        rep.note(f"drawing counterexample {drawn + 1}: Vp/Ve = {pt.ratio:g}, {pt.evader}, trajectory {r['index']}")
        tensors, _ = cached_tensors(geom, pt.ratio, 1.0)
        name = picture_name(pt.ratio, pt.evader, r["index"])
        draw_counterexample(geom, tensors, pt.spec, r["index"], out / name, note=r["diagnosis"])
        r["picture"] = name
    data = summary(geom, plan, points, cr, tensors_meta, bounds, time.perf_counter() - t0)
    data["resumed_points"] = sum(1 for p in points if p.resumed)
    write_outputs(out, data, points)
    shutil.rmtree(folder, ignore_errors=True)  # the outputs hold everything now
    return data


def verdict(points: list[PointResult], plan: VerifyPlan) -> dict:
    """Whether the counterexamples vanish as the step shrinks, from the per-trajectory reruns and the
    whole-run counts (those of the evader leaving W set apart: a kernel fault, not the method).

    ``none``: no counterexample; ``artefact``: every counterexample is the evader outside W or an
    escape that exact geometry does not confirm; ``discretisation``: none of the other counterexamples
    is still one at the finest step, and the whole-run reruns at the finest step have none either;
    ``gap``: some are. The counts behind it are returned with it."""
    finest = f"dt/{max(plan.factors)}" if plan.factors and max(plan.factors) > 1 else None
    ces = [(pt, r) for pt in points for r in pt.rows if r["counterexample"]]
    real = [(pt, r) for pt, r in ces if not (r["evader_outside_w"] or r["exact_surveillance"])]
    persist = {}
    for name in ([f"dt/{f}" for f in plan.factors if f > 1] + [f"K={k}" for k in plan.headings]
                 + (["exact"] if plan.exact else [])):
        got = [pt.refinement.get(r["index"], {}).get(name) for pt, r in real]
        got = [g for g in got if g is not None]
        persist[name] = {"rerun": len(got), "still_escape": sum(g["escaped"] for g in got),
                         "still_counterexample": sum(g["real_counterexample"] for g in got)}
    whole, exact_checks = {}, {}
    for pt in points:
        for name, t in pt.whole.items():
            if name.endswith(" exact"):
                c = exact_checks.setdefault(name, {"rerun": 0, "still_escape": 0, "counterexamples": 0})
                for key in c:
                    c[key] += t[key]
                continue
            w = whole.setdefault(name, {"n": 0, "escaped": 0, "counterexamples": 0, "counterexamples_real": 0})
            w["n"] += t["n"]
            w["escaped"] += t["escaped"]["count"]
            w["counterexamples"] += t["counterexamples"]["count"]
            w["counterexamples_real"] += t["counterexamples_real"]
    if not ces:
        kind = "none"
        text = "no counterexample: every escape came after an S-empty step or a negative slack"
    elif not real:
        kind = "artefact"
        text = (f"all {len(ces)} counterexamples are kernel artefacts (the evader outside W, or an escape exact "
                "geometry does not confirm), none is a gap in the method")
    else:
        p_fin = persist.get(finest, {}).get("still_counterexample", 0) if finest else len(real)
        w_fin = whole.get(finest, {}).get("counterexamples_real", 0) if finest else 0
        if finest and p_fin == 0 and w_fin == 0:
            kind = "discretisation"
            text = (f"the {len(real)} counterexamples vanish as the step shrinks: none is still one at {finest} "
                    f"(per trajectory), and the whole-run reruns at {finest} have none")
        else:
            kind = "gap"
            text = (f"counterexamples persist as the step shrinks: {p_fin} of {len(real)} are still counterexamples "
                    f"at {finest}, the whole-run reruns at {finest} have {w_fin}: a gap in the method "
                    "(or in its implementation), not discretisation")
    notes = []
    if finest and "dt" in whole and finest in whole:
        a, b = whole["dt"], whole[finest]
        lo_b, _ = wilson_interval(b["escaped"], b["n"])
        _, hi_a = wilson_interval(a["escaped"], a["n"])
        if lo_b > hi_a:  # the 95 % intervals do not overlap
            text_n = (f"whole-run escapes grow as the step shrinks ({a['escaped']} of {a['n']} at dt, "
                      + ", ".join(f"{whole[k]['escaped']} at {k}" for k in whole if k != "dt") + ")")
            c = exact_checks.get(f"{finest} exact")
            if c and c["rerun"]:
                text_n += (f"; of {c['rerun']} of the escapes at {finest} rerun with exact geodesics, {c['still_escape']} "
                           "still escape" + (": the growth is the distance field's resolution (its error does not "
                                             "shrink with the pursuer's step vp·Δt), not the method"
                                             if c["still_escape"] <= c["rerun"] // 4 else ""))
            notes.append(text_n)
    return {"kind": kind, "text": text, "counterexamples": len(ces), "counterexamples_real": len(real),
            "finest": finest, "per_trajectory": persist, "whole_run": whole, "whole_run_exact": exact_checks,
            "notes": notes}


def summary(geom: MapGeometry, plan: VerifyPlan, points: list[PointResult], cr, tensors_meta: dict, bounds: dict,
            wall_s: float) -> dict:
    """Everything verify.json holds."""
    import jax

    pts = []
    for pt in points:
        ce_rows = [r for r in pt.rows if r["counterexample"]]
        pts.append({
            "ratio": pt.ratio, "evader": pt.evader, "seed": pt.spec.seed, "parameters": pt.spec.as_dict(),
            "tally": pt.tally, "seconds": pt.seconds,
            "counterexamples": [{**r, "refinement": pt.refinement.get(r["index"], {})} for r in ce_rows],
            "sampled_escapes": [{"index": i, "refinement": pt.refinement.get(i, {})} for i in pt.sampled],
            "whole_run_refinement": pt.whole,
        })
    return {
        "map": geom.spec.name, "map_sha256": geom.spec.sha256, "map_source": str(geom.spec.source),
        "pe_jax_version": pe_jax.__version__, "plan": dataclasses.asdict(plan), "seed": plan.seed,
        "critical_ratio": cr, "ratios": list(plan.ratios), "pursuer": "s_set", "guard": "eq31", "starts": "guarded",
        "geodesic": "field", "float": "float64" if jax.config.jax_enable_x64 else "float32",
        "device": jax.devices()[0].device_kind, "field_error_bound": bounds,
        "field_spacing": {r: m["field_spacing"] for r, m in tensors_meta.items()}, "tensors": tensors_meta,
        "points": pts, "verdict": verdict(points, plan), "wall_s": wall_s,
        "refinement_note": ("reruns keep the seed, the trajectory index and its start; at Δt/f the run has "
                            "f·steps steps and the random walk's heading noise per step is divided by √f; "
                            "noise is drawn per step from the trajectory's key, so the random walk and the "
                            "RVG tour follow other paths at another step, the deterministic evaders the same one"),
    }


# ----------------------------------------------------------------------------------------------
# outputs


def _json_default(x):
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(type(x))


def write_outputs(out: Path, data: dict, points: list[PointResult]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "verify.json").write_text(json.dumps(data, indent=1, default=_json_default) + "\n")
    with (out / "escapes.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(ESCAPE_CSV_COLUMNS) + ["diagnosis", "picture"], extrasaction="ignore")
        w.writeheader()
        for pt in points:
            for r in pt.rows:
                w.writerow({**r, "picture": r.get("picture", "")})
    (out / "report.md").write_text(report_markdown(data))


def _pct(s: dict) -> str:
    return f"{s['count']} ({100 * s['rate']:.2f} %, [{100 * s['ci_low']:.2f}, {100 * s['ci_high']:.2f}])"


def _table(header: list[str], rows: list[list]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return out + ["| " + " | ".join(str(x) for x in r) + " |" for r in rows]


def _yn(o: dict | None) -> str:
    if o is None:
        return "–"
    if not o["escaped"]:
        return "no escape"
    return "CE" if o["counterexample"] else f"escape ({o['cause'] or 'no S-empty'})"


def report_markdown(data: dict) -> str:
    """report.md: the tables a reader needs, from verify.json's numbers."""
    plan = data["plan"]
    v = data["verdict"]
    L = [f"# verify: {data['map']}", "",
         f"Guarded S-set pursuer (`s_set`, guard `eq31`) from guarded starts, field geodesics ({data['float']}); "
         f"Ve = 1, Vp = ratio; n = {plan['n']} per (ratio, evader), {plan['steps']} steps of Δt = {plan['dt']:g} "
         f"(horizon {plan['steps'] * plan['dt']:g}), K = {plan['n_headings']} pursuer headings, seed {plan['seed']}. "
         f"Map SHA-256 `{data['map_sha256']}`, pe-jax {data['pe_jax_version']}, device {data['device']}; "
         f"{data['wall_s']:.0f} s.", "",
         f"Critical ratio (environment only): {data['critical_ratio']}; ratios {', '.join(f'{r:g}' for r in data['ratios'])}.",
         "", "A **counterexample** is an escape whose previous step was in the guarded S set (`in_s_before_escape`) "
         "with slack ≥ 0 (`slack_before_escape`): the guarantee says it cannot happen.", "",
         "## Verdict", "", f"**{v['kind']}**: {v['text']}.", ""]
    L += ["## Escapes", "",
          "Counts of n with the Wilson 95 % interval in brackets; *cause* is the first S-empty step's cause "
          "among the escaped; *outside W*: escapes whose end point lies outside W (float64 check).", ""]
    rows = []
    for p in data["points"]:
        t = p["tally"]
        rows.append([f"{p['ratio']:g}", p["evader"], t["n"], _pct(t["escaped"]), t["by_kind"]["type1"]["count"],
                     t["by_kind"]["type2"]["count"], t["by_cause"]["region"]["count"], t["by_cause"]["threat"]["count"],
                     t["by_cause"]["guard"]["count"], t["in_s_before_escape"], _pct(t["counterexamples"]),
                     t.get("evader_outside_w", 0), t.get("exact_surveillance", 0), f"{p['seconds']:.0f}"])
    L += _table(["Vp/Ve", "evader", "n", "escaped", "type 1", "type 2", "cause region", "threat", "guard",
                 "in S before", "counterexamples", "outside W", "exact: surveilled", "s"], rows)
    L += ["", "## Counterexamples", ""]
    ces = [(p, c) for p in data["points"] for c in p["counterexamples"]]
    if not ces:
        L += ["None.", ""]
    else:
        rows = []
        for p, c in ces:
            ref = c["refinement"]
            rows.append([f"{p['ratio']:g}", p["evader"], p["seed"], c["index"], c["escape_step"],
                         f"{c['escape_time']:.3g}", c["kind"], c["cause"], c["region"], f"{c['slack_before']:.3g}",
                         c["diagnosis"] or "–"]
                        + [_yn(ref.get(k)) for k in _variant_names(plan)]
                        + [f"[png]({c['picture']})" if c.get("picture") else ""])
        L += _table(["Vp/Ve", "evader", "seed", "index", "step", "t", "kind", "cause", "region", "slack before",
                     "diagnosis"] + _variant_names(plan) + ["picture"], rows)
        L += ["", "Refinement columns: the same seed, index and start rerun at that setting (CE: still a "
              "counterexample; escape (cause): still escapes, after an S-empty step of that cause; no escape)."]
        L += [""] + [f"![{c['picture']}]({c['picture']})" for _, c in ces if c.get("picture")] + [""]
    L += ["## Refinement of single trajectories", ""]
    rows = []
    for label, key in (("counterexamples", "counterexamples"), ("sampled other escapes", "sampled_escapes")):
        items = [c["refinement"] for p in data["points"] for c in p[key]]
        for name in _variant_names(plan):
            got = [r[name] for r in items if name in r]
            if got:
                own = name == f"K={plan['n_headings']}"
                rows.append([label, name + (" (the run)" if own else ""), len(got), sum(g["escaped"] for g in got),
                             sum(g["counterexample"] for g in got), sum(g["real_counterexample"] for g in got)])
    L += _table(["trajectories", "rerun at", "rerun", "still escape", "still counterexample",
                 "of which not artefacts"], rows) if rows else ["None."]
    L += ["", "## Whole runs at smaller steps", "",
          f"The first {plan['refine_n']} trajectories of each point (same seeds and starts) at Δt, Δt/f.", ""]
    names = ["dt"] + [f"dt/{f}" for f in plan["factors"] if f > 1]
    rows = []
    for p in data["points"]:
        w = p["whole_run_refinement"]
        if not w:
            continue
        rows.append([f"{p['ratio']:g}", p["evader"], w["dt"]["n"]]
                    + [_pct(w[k]["escaped"]) if k in w else "–" for k in names]
                    + [w[k]["counterexamples"]["count"] if k in w else "–" for k in names])
    L += _table(["Vp/Ve", "evader", "n"] + [f"escaped at {k}" for k in names] + [f"CE at {k}" for k in names], rows) \
        if rows else ["Not run (--refine-n 0)."]
    checks = [(p, k, w) for p in data["points"] for k, w in p["whole_run_refinement"].items() if k.endswith(" exact")]
    if checks:
        L += ["", f"The escapes of the finest whole runs (up to {plan['sample']} per point) rerun with exact "
              "geodesics at the same step:", "",
              *_table(["Vp/Ve", "evader", "at", "rerun", "still escape", "counterexamples"],
                      [[f"{p['ratio']:g}", p["evader"], k.removesuffix(" exact"), w["rerun"], w["still_escape"],
                        w["counterexamples"]] for p, k, w in checks])]
    for note in v.get("notes", []):
        L += ["", f"**Note**: {note}"]
    per = v["per_trajectory"]
    L += ["", "Totals behind the verdict (counterexamples that are not kernel artefacts): "
          + "; ".join(f"{k}: {x['still_counterexample']} of {x['rerun']} still counterexamples" for k, x in per.items())
          + "; whole runs: " + "; ".join(f"{k}: {x['counterexamples_real']} counterexamples, {x['escaped']} escapes "
                                         f"in {x['n']}" for k, x in v["whole_run"].items()) + ".", "",
          "Field spacing h per ratio: " + ", ".join(f"{r}: {h:.3g}" for r, h in data.get("field_spacing", {}).items())
          + " (the guard's field error bound √2·h·(1 + Vp/Ve): "
          + ", ".join(f"{r}: {b:.3g}" for r, b in data["field_error_bound"].items()) + ").", "",
          f"Note: {data['refinement_note']}.", ""]
    return "\n".join(L) + "\n"


def _variant_names(plan: dict) -> list[str]:
    return ([f"dt/{f}" for f in plan["factors"] if f > 1] + [f"K={k}" for k in plan["headings"]]
            + (["exact"] if plan["exact"] else []))
