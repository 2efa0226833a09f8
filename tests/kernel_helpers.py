"""Shared set-up for kernel tests: tensors per fixture, random surveilled start states, the kernel
and the reference run with the same knobs. Importing it changes no JAX setting: tests that compare the
kernel with the float64 reference run under the ``x64`` marker (conftest.py), which enables x64 for
the test alone."""

from __future__ import annotations

from functools import lru_cache

import jax
import numpy as np
import shapely

import pe_jax.kernel as K
import pe_jax.tensors as PT
from helpers import geometry
from pe_jax.spec import RunSpec
from precompute import omega as O
from precompute import tensors as T
from sims.reference import Reference

RATIO = {"l_shape": 1.0, "spike": 5 * 2**0.5 / 4, "zigzag4": 1.0, "pillar5": 1.2, "office58": 1.1}


@lru_cache(maxsize=None)
def setup(name: str, ratio: float | None = None):
    """(geometry, Ω result, float64 device tensors) at Vp/Ve = ratio (Ve = 1). Needs x64."""
    import jax

    if not jax.config.jax_enable_x64:
        raise RuntimeError("kernel_helpers.setup needs x64: mark the test with @pytest.mark.x64")
    g = geometry(name)
    res = O.compute_omega(g, RATIO.get(name, 1.0) if ratio is None else ratio)
    return g, res, PT.to_device(T.build_tensors(g, res), dtype=np.float64)


def spec_for(name: str, steps: int, dt: float = 0.05, **settings) -> RunSpec:
    """The RunSpec of the kernel tests on fixture ``name``: Vp/Ve = RATIO (Ve = 1), exact geodesics
    unless ``settings`` say otherwise."""
    return RunSpec(vp=settings.pop("vp", RATIO.get(name, 1.0)), ve=1.0, dt=dt, steps=steps,
                   geodesic=settings.pop("geodesic", "exact"), **settings)


def kernel_for(g, t, spec: RunSpec, dtype=np.float64):
    """(SimConfig, SimParams) of ``spec`` on geometry g's device tensors t."""
    prm = spec.kernel_params(g.spec.tol.scale, dtype)
    return spec.kernel_config(t, prm if spec.geodesic == "field" else None), prm


def random_points(g, n: int, rng) -> np.ndarray:
    """n points uniform in W (rejection from the bounding box). → (n, 2)"""
    xmin, ymin, xmax, ymax = g.spec.polygon.bounds
    out = []
    while sum(len(o) for o in out) < n:
        p = rng.uniform([xmin, ymin], [xmax, ymax], size=(4 * n, 2))
        out.append(p[shapely.contains_xy(g.spec.polygon, p[:, 0], p[:, 1])])
    return np.concatenate(out)[:n]


def surveilled_starts(g, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """n (E, P) pairs uniform in W with surveillance holding. → (n, 2), (n, 2)"""
    rng = np.random.default_rng(seed)
    E, P = [], []
    while len(E) < n:
        e, p = random_points(g, 1, rng)[0], random_points(g, 1, rng)[0]
        if g.surveillance_holds(e, p):
            E.append(e)
            P.append(p)
    return np.array(E), np.array(P)


def run_kernel(name, pursuer, E0, P0, z, dt, evader="random_walk", heading0=None):
    g, res, t = setup(name)
    cfg, prm = kernel_for(g, t, spec_for(name, z.shape[1], dt, pursuer=pursuer, evader=evader))
    h0 = np.zeros(len(E0)) if heading0 is None else heading0
    final, _ = K.simulate_batch_with_noise(cfg, prm, t, K.initial_state(E0, P0, h0), z)
    return final


#: XLA options for the short kernel runs (a few trajectories) whose cost is their compile: LLVM's
#: optimisation off. The suite compiles everything else at -O1 (tests/xla_flags.py), where the
#: programs' run time matters too; at -O0 a kernel compiles in about 60 % of the time and runs 5×
#: slower (README, "Tests" under Measured).
SHORT_RUN_OPTIONS = {"xla_backend_optimization_level": 0}
#: the kernel's rollout_batch_with_noise, jitted again with :data:`SHORT_RUN_OPTIONS` (jit's own cache
#: keys it by configuration, shapes and x64, as the kernel's)
_short_rollout = jax.jit(K.rollout_batch_with_noise.__wrapped__, static_argnums=0, compiler_options=SHORT_RUN_OPTIONS)


def simulate_short_run(cfg, prm, t, s0, z, w):
    """K.simulate_batch_with_noise with its rollout compiled with :data:`SHORT_RUN_OPTIONS` (the
    start's program is the kernel's own)."""
    return _short_rollout(cfg, prm, t, K.start_batch(cfg, prm, t, s0), z, w)


# ----------------------------------------------------------------------------------------------
# policies against the reference (tests/test_policies.py): more of the kernel's knobs, the same
# run of the reference, and a diagnosis of where a kernel and a reference trajectory part ways


def run_kernel_traced(name, pursuer, E0, P0, z, dt, evader="random_walk", heading0=None, *, w=None,
                      waypoints=None, n_headings=32, evader_headings=16, turn_sigma=0.3, trace_stride=0):
    """As :func:`run_kernel` with the other knobs of SimConfig/SimParams, returning (final, trace)
    (trace None when trace_stride = 0). ``w`` (B, steps) are rvg_tour's uniforms (zeros if None)."""
    g, res, t = setup(name)
    wp = () if waypoints is None else tuple(tuple(float(c) for c in p) for p in np.asarray(waypoints).reshape(-1, 2))
    cfg, prm = kernel_for(g, t, spec_for(name, z.shape[1], dt, pursuer=pursuer, evader=evader, n_headings=n_headings,
                                         evader_headings=evader_headings, trace_stride=trace_stride,
                                         turn_sigma=turn_sigma, waypoints=wp))
    h0 = np.zeros(len(E0)) if heading0 is None else heading0
    ww = np.zeros_like(z) if w is None else w
    return K.simulate_batch_with_noise(cfg, prm, t, K.initial_state(E0, P0, h0), z, ww)


def make_reference(name, pursuer, steps, dt, evader="random_walk", *, waypoints=None, n_headings=32,
                   evader_headings=16, turn_sigma=0.3, vp=None):
    """A sims.reference.Reference for the fixture at RATIO (Ve = 1) with the kernel tests' knobs."""
    g, res, _ = setup(name)
    wp = () if waypoints is None else tuple(tuple(float(c) for c in p) for p in np.asarray(waypoints).reshape(-1, 2))
    spec = spec_for(name, steps, dt, vp=RATIO.get(name, 1.0) if vp is None else vp, n_headings=n_headings,
                    evader=evader, pursuer=pursuer, turn_sigma=turn_sigma, evader_headings=evader_headings,
                    waypoints=wp)
    return Reference(g, res, spec)


def run_reference(name, pursuer, E0, P0, z, dt, evader="random_walk", heading0=None, *, w=None, waypoints=None,
                  n_headings=32, evader_headings=16, turn_sigma=0.3, trace_stride=0, vp=None):
    """sims.reference on each trajectory of the batch, with the same knobs as :func:`run_kernel_traced`.
    → list of Reference.run dicts"""
    ref = make_reference(name, pursuer, z.shape[1], dt, evader, waypoints=waypoints, n_headings=n_headings,
                         evader_headings=evader_headings, turn_sigma=turn_sigma, vp=vp)
    h0 = np.zeros(len(E0)) if heading0 is None else heading0
    return [ref.run(E0[i], P0[i], float(h0[i]), z[i], None if w is None else w[i], trace_stride)
            for i in range(len(E0))]


def first_divergence(path, E_trace, P_trace, E0, P0, atol):
    """The first step t where a reference ``path`` [(E_t, P_t), t = 0..T] and the kernel's stride-1
    trace (E_trace, P_trace: (T, 2), the states after steps 1..T) differ by more than ``atol``.
    → (t, |ΔE_t|, |ΔP_t|) or None if they never do."""
    E_k = np.concatenate([np.asarray(E0, dtype=np.float64)[None], np.asarray(E_trace)], axis=0)
    P_k = np.concatenate([np.asarray(P0, dtype=np.float64)[None], np.asarray(P_trace)], axis=0)
    E_r = np.array([e for e, _ in path])
    P_r = np.array([p for _, p in path])
    n = min(len(E_r), len(E_k))
    dE = np.linalg.norm(E_r[:n] - E_k[:n], axis=1)
    dP = np.linalg.norm(P_r[:n] - P_k[:n], axis=1)
    bad = np.flatnonzero((dE > atol) | (dP > atol))
    if not len(bad):
        return None
    t = int(bad[0])
    return t, float(dE[t]), float(dP[t])


def describe_disagreements(label, idx, k_steps, refs, E0, P0, trace, atol, reference=None):
    """One line per disagreeing trajectory: both escape steps, the first divergent step and the
    positions there (``trace``: the kernel's stride-1 Trace of the whole batch). With ``reference``
    (the Reference that made ``refs``), a pursuer that parts first also gets the reference's S-set
    view of that step: its chosen candidate, the candidates whose min slack ties with it within
    1e-9·scale, and the candidate the kernel moved to. → list of lines"""
    lines = []
    E_tr, P_tr = np.asarray(trace.E), np.asarray(trace.P)
    for i in idx:
        r = refs[i]
        line = (f"{label} trajectory {i}: kernel escape step {int(k_steps[i])}, reference {r['escape_step']}; "
                f"start E={E0[i].tolist()}, P={P0[i].tolist()}")
        div = first_divergence(r["path"], E_tr[i], P_tr[i], E0[i], P0[i], atol)
        if div is None:
            line += "; positions never differ by more than %.1e" % atol
        else:
            t, dE, dP = div
            E_k = E0[i] if t == 0 else E_tr[i, t - 1]
            P_k = P0[i] if t == 0 else P_tr[i, t - 1]
            choice = r["evader_choice"][t - 1] if 0 < t <= len(r["evader_choice"]) else None
            E_r, P_r = r["path"][t]
            line += (f"; first divergent step {t}: |ΔE|={dE:.3e}, |ΔP|={dP:.3e}; reference E={E_r.tolist()}, "
                     f"P={P_r.tolist()} (evader choice {choice}); kernel E={E_k.tolist()}, P={P_k.tolist()}")
            if reference is not None and t > 0 and dE <= atol:
                line += "; " + _pursuer_view(reference, E_r, r["path"][t - 1][1], P_k, atol)
        lines.append(line)
    return lines


def _pursuer_view(reference, E_new, P_prev, P_kernel, atol) -> str:
    """The reference's pursuer decision for (E_{t+1}, P_t), for a divergence report."""
    _, _, _, det = reference.pursuer_step(E_new, P_prev)
    cands, slack = det["candidates"], det["min_slack"]
    score = np.where(det["in_s"], slack, -np.inf) if det["in_s"].any() else slack
    best = int(np.argmax(score))
    ties = np.flatnonzero(np.abs(score - score[best]) <= 1e-9 * reference.geom.spec.tol.scale).tolist()
    near = np.linalg.norm(cands - np.asarray(P_kernel), axis=1)
    k = int(np.argmin(near))
    kernel_cand = k if near[k] <= atol else None
    return (f"reference S set: {int(det['in_s'].sum())}/{len(cands)} candidates in S, chose {det.get('chosen', best)} "
            f"(min slack {float(slack[best])!r}), ties within 1e-9·scale: {ties}; kernel moved to candidate {kernel_cand}"
            + ("" if kernel_cand is None else f" (reference min slack {float(slack[kernel_cand])!r})"))


@lru_cache(maxsize=None)
def trajectory_inputs(name: str, steps: int, n: int = 64):
    """The policy tests' batch: n surveilled starts (seed 3, as test_kernel's), start headings,
    normals z (n, steps) and uniforms w (n, steps). → (E0, P0, heading0, z, w)"""
    g, _, _ = setup(name)
    E0, P0 = surveilled_starts(g, n, seed=3)
    rng = np.random.default_rng(4)
    z = rng.standard_normal((n, steps))
    h0 = rng.uniform(0, 2 * np.pi, n)
    w = rng.uniform(size=(n, steps))
    return E0, P0, h0, z, w
