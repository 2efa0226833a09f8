"""Shared set-up for kernel tests: x64 JAX, tensors per fixture, random surveilled start states."""

from __future__ import annotations

from functools import lru_cache

import jax

jax.config.update("jax_enable_x64", True)  # the kernel is compared with float64 references

import numpy as np  # noqa: E402
import shapely  # noqa: E402

import pe_jax.kernel as K  # noqa: E402
import pe_jax.tensors as PT  # noqa: E402
from helpers import geometry  # noqa: E402
from precompute import omega as O  # noqa: E402
from precompute import tensors as T  # noqa: E402

RATIO = {"l_shape": 1.0, "spike": 5 * 2**0.5 / 4, "zigzag4": 1.0, "pillar5": 1.2, "office58": 1.1}


@lru_cache(maxsize=None)
def setup(name: str, ratio: float | None = None):
    """(geometry, Ω result, device tensors) at Vp/Ve = ratio (Ve = 1)."""
    g = geometry(name)
    res = O.compute_omega(g, RATIO.get(name, 1.0) if ratio is None else ratio)
    return g, res, PT.to_device(T.build_tensors(g, res), dtype=np.float64)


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
    ratio = RATIO.get(name, 1.0)
    cfg = K.config_for(t, steps=z.shape[1], pursuer=pursuer, evader=evader)
    prm = K.make_params(ratio, 1.0, dt, 0.3, g.spec.tol.scale, dtype=np.float64)
    h0 = np.zeros(len(E0)) if heading0 is None else heading0
    final, _ = K.simulate_batch_with_noise(cfg, prm, t, K.initial_state(E0, P0, h0), z)
    return final
