"""High-level simulation: start states, one batched run, per-trajectory tables and a summary.

Host-side glue around :mod:`pe_jax.kernel`: it builds or loads MapTensors, draws start states with
precompute's exact geometry (in blocks of :data:`START_BLOCK`, so a trajectory's start depends on the
seed and its index only), runs the jitted batch in chunks (so memory stays flat; with several devices
each batch is sharded over them) and, to report progress within a chunk, its time scan in segments
(the kernel's numbers bit for bit), and turns the results into NumPy columns and a JSON-ready summary.
Any part [lo, hi) of a run can be simulated alone (:func:`run`): the sweep executors split runs so.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import socket
from collections.abc import Callable
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jax.sharding import Mesh, NamedSharding, PartitionSpec

import pe_jax
import pe_jax.kernel as K
import pe_jax.tensors as PT
from pe_jax import fields
from pe_jax.spec import ESCAPE_KINDS, S_EMPTY_CAUSES, RunSpec
from precompute.build import MapGeometry, cache_dir  # cache_dir: one folder for geometry and tensors
from precompute.errors import PeJaxError
from precompute.omega import compute_omega, default_spacing
from precompute.starts import eq31_starts, random_starts
from precompute.maptensors import (FORMAT_VERSION, GUARD_CODE_DTYPE, GUARD_CODE_INF, ArtifactError, MapTensors,
                                   load_tensors, save_tensors)
from precompute.tensors import build_tensors
from precompute.tolerances import kernel_tolerance

RESULT_COLUMNS = ("escaped", "escape_step", "los_lost_step", "first_s_empty_step", "s_empty_steps",
                  "min_slack", "E_x", "E_y", "P_x", "P_y", "E0_x", "E0_y", "P0_x", "P0_y", "start_in_s",
                  "start_guarded", "first_s_empty_cause", "escape_kind", "escape_region", "in_s_before_escape",
                  "slack_before_escape")
#: the kernel's coded columns, written as their names ("" for code 0: none)
CODED_COLUMNS = {"escape_kind": ESCAPE_KINDS, "first_s_empty_cause": S_EMPTY_CAUSES}


def map_tensors(geom: MapGeometry, vp: float, ve: float, method: str = "fixedpoint", paths: str = "tree",
                spacing: float | None = None) -> tuple[MapTensors, dict]:
    """MapTensors for a speed pair, with the metadata that identifies them."""
    res = compute_omega(geom, vp / ve, method, paths, spacing=spacing)
    meta = {"map": geom.spec.name, "map_sha256": geom.spec.sha256, "vp": vp, "ve": ve, "method": method,
            "paths": paths if method == "thesis" else None, "spacing": res.legs.spacing,
            "empty_borders": len(res.empty_states()), "pe_jax_version": pe_jax.__version__}
    return build_tensors(geom, res), meta


def _cache_entry(geom: MapGeometry, vp, ve, method, paths, spacing, field) -> tuple[dict, Path]:
    key = {"map_sha256": geom.spec.sha256, "vp": float(vp), "ve": float(ve), "method": method,
           "paths": paths if method == "thesis" else None, "spacing_arg": spacing,
           # the spacing used, so that a change of the default's rule never reads old samples
           "spacing": float(default_spacing(geom) if spacing is None else spacing), "field": field,
           "x64": bool(jax.config.jax_enable_x64), "pe_jax_version": pe_jax.__version__}
    digest = hashlib.sha256(json.dumps([key, FORMAT_VERSION], sort_keys=True).encode()).hexdigest()[:20]
    return key, cache_dir() / f"{geom.spec.name}-{digest}.npz"


def tensors_cache_path(geom: MapGeometry, vp: float, ve: float, method: str = "fixedpoint", paths: str = "tree",
                       spacing: float | None = None, field: bool = True) -> Path:
    """The file :func:`cached_tensors` keeps these tensors in. Its name is the map's name and a hash of
    the map's SHA-256 with every build parameter: the artifact's address, the same on every machine
    with the same pe-jax version."""
    return _cache_entry(geom, vp, ve, method, paths, spacing, field)[1]


def cached_tensors(geom: MapGeometry, vp: float, ve: float, method: str = "fixedpoint", paths: str = "tree",
                   spacing: float | None = None, field: bool = True,
                   on_stage: Callable[[str], None] | None = None) -> tuple[MapTensors, dict]:
    """:func:`map_tensors` (with the distance field if ``field``) through an on-disk cache keyed by
    the map's SHA-256 and every parameter, so a sweep or a second run does not rebuild them. A
    corrupt or stale cache file is rebuilt (and overwritten: it is the cache's, not the user's)."""
    key, path = _cache_entry(geom, vp, ve, method, paths, spacing, field)
    if path.exists():
        try:
            t, meta = load_tensors(path, {k: key[k] for k in ("map_sha256", "vp", "ve")})
            if t.has_field or not field:
                return t, meta
        except ArtifactError:
            pass
    if on_stage:
        on_stage("Ω-borders and tensors")
    t, meta = map_tensors(geom, vp, ve, method, paths, spacing)
    if field:
        if on_stage:
            on_stage("distance field")
        t = with_field(geom, t)
    meta = {"format_version": FORMAT_VERSION, **meta, **key}  # as a cache hit returns it (load_tensors)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{socket.gethostname()}.{os.getpid()}.tmp")  # hosts may share the cache
    save_tensors(tmp, t, meta)
    os.replace(tmp, path)  # atomic: concurrent runs never see half a file
    return t, meta


def with_field(geom: MapGeometry, tensors: MapTensors, on_progress: Callable[[int, int], None] | None = None) -> MapTensors:
    """``tensors`` with the distance field filled in (built once per process and map tensors; a
    saved file from `pe-jax precompute` already has it)."""
    if tensors.has_field:
        return tensors
    key = (id(tensors), jax.config.jax_enable_x64)
    if key not in _FIELD_CACHE:
        _FIELD_CACHE.clear()  # one map at a time: a field is tens of MB
        tol = kernel_tolerance(geom.spec.tol.scale, x64=jax.config.jax_enable_x64)
        _FIELD_CACHE[key] = (tensors, fields.with_field(tensors, tol, on_progress=on_progress))
    return _FIELD_CACHE[key][1]


_FIELD_CACHE: dict = {}


def with_guard_field(geom: MapGeometry, tensors: MapTensors,
                     on_progress: Callable[[int, int], None] | None = None) -> MapTensors:
    """``tensors`` with the eq. 3.1 guard's field columns (:func:`pe_jax.fields.guard_field`). They do
    not depend on the speeds, so they are cached on disk once per map, field grid and float width
    (next to the tensors, ``guard-*.npy``), and once per process."""
    if tensors.has_guard_field:
        return tensors
    x64 = bool(jax.config.jax_enable_x64)
    frame = np.asarray(tensors.field_frame, dtype=np.float64)
    key = {"map_sha256": geom.spec.sha256, "frame": frame.tolist(), "grid": list(tensors.field_node_inside.shape),
           "regions": tensors.num_regions, "x64": x64, "pe_jax_version": pe_jax.__version__}
    digest = hashlib.sha256(json.dumps([key, FORMAT_VERSION], sort_keys=True).encode()).hexdigest()[:20]
    if digest not in _GUARD_CACHE:
        _GUARD_CACHE.clear()  # one map at a time: 2N columns per node
        path = cache_dir() / f"guard-{geom.spec.name}-{digest}.npy"
        values = None
        if path.exists():
            try:
                values = _load_guard_values(path, (*tensors.field_node_inside.shape, 2 * tensors.num_regions))
            except (OSError, ValueError, EOFError):
                values = None  # corrupt: the cache's own file, rebuilt
        if values is None:
            tol = kernel_tolerance(geom.spec.tol.scale, x64=x64)
            values = fields.guard_field(tensors, tol, on_progress=on_progress)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".{socket.gethostname()}.{os.getpid()}.tmp.npy")
            np.save(tmp, np.asarray(values))  # a view of the device array on the CPU, not a copy
            os.replace(tmp, path)
        _GUARD_CACHE[digest] = values
    return tensors._replace(guard_values=_GUARD_CACHE[digest])


#: The saved guard field is read into the device this many bytes at a time.
GUARD_READ_BYTES = 64 << 20


def _load_guard_values(path, shape):
    """The guard field saved at ``path`` (``.npy``) read into a device array GUARD_READ_BYTES at a
    time, so that it is never held whole on the host too; None if its shape is not ``shape``. A
    corrupt file raises OSError, ValueError or EOFError."""
    with open(path, "rb") as f:
        version = np.lib.format.read_magic(f)
        read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        file_shape, fortran_order, dtype = read_header(f)
        if tuple(file_shape) != tuple(shape) or fortran_order or dtype != GUARD_CODE_DTYPE:
            return None
        gx, gy, columns = shape
        values = jnp.full(shape, GUARD_CODE_INF, dtype)
        per = max(1, GUARD_READ_BYTES // (gy * columns * dtype.itemsize))  # grid columns per read
        for i0 in range(0, gx, per):
            n = min(per, gx - i0)
            slab = np.fromfile(f, dtype=dtype, count=n * gy * columns)
            if slab.size != n * gy * columns:
                raise EOFError(f"{path}: truncated")
            values = fields.set_nodes(values, np.arange(i0 * gy, (i0 + n) * gy), slab.reshape(n * gy, columns))
    return values


_GUARD_CACHE: dict = {}


#: Start states and initial headings are drawn in blocks of this many trajectories, block b from its
#: own generator (:func:`block_rng`), always in full: a trajectory's start depends on the seed and its
#: index alone, not on n nor on how a run is split into chunks, tasks or devices.
START_BLOCK = 512


def block_rng(seed: int, block: int) -> np.random.Generator:
    """The generator of start block ``block``: SeedSequence(seed)'s child number ``block`` (as
    ``SeedSequence(seed).spawn`` would make it, without making the ones before)."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(int(block),)))


def _span(spec: RunSpec, lo: int, hi: int | None) -> tuple[int, int]:
    hi = spec.n if hi is None else int(hi)
    lo = int(lo)
    if not 0 <= lo < hi <= spec.n:
        raise PeJaxError(f"trajectories [{lo}, {hi}) are not a non-empty part of the run's 0..{spec.n - 1}")
    return lo, hi


def check_fixed_start(geom: MapGeometry, spec: RunSpec) -> tuple[np.ndarray, np.ndarray] | None:
    """``spec.start`` as float64 (E, P), refused (PeJaxError naming the problem) unless both players
    are in W and surveillance holds at t = 0: a start without it is no game (it would count as an
    escape at step 1). None without a fixed start. Cheap: callers check before building tensors."""
    if spec.start is None:
        return None
    E, P = (np.asarray(x, dtype=np.float64) for x in spec.start)
    geom.spec.require_inside(E, "the evader's start")
    geom.spec.require_inside(P, "the pursuer's start")
    if not geom.surveillance_holds(E, P):
        raise PeJaxError(f"start: the pursuer at ({P[0]:g}, {P[1]:g}) does not keep the evader at ({E[0]:g}, "
                         f"{E[1]:g}) under strong mutual visibility (no region of P is MVG-adjacent to a region "
                         "of E): the evader has escaped before the first step; choose a start where "
                         "surveillance holds")
    return E, P


def run_starts(geom: MapGeometry, spec: RunSpec, lo: int = 0, hi: int | None = None,
               tensors: MapTensors | None = None, *, kernel=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(E, P, heading) at t = 0 of trajectories [lo, hi) of the run, as :func:`run` draws them: the
    scenario's or fixed start, or drawn as ``spec.starts`` says, block by block (:data:`START_BLOCK`).
    ``starts="s_set"`` decides P_0 ∈ S(E_0, P_0) with the kernel on ``tensors`` (required then; or
    ``kernel``, :func:`kernel_setup`'s result, when the caller has it), in the run's own mode and float
    width; ``starts="guarded"`` also needs the exact eq. 3.1 guard (the kernel's ``start_guarded``).
    → (m, 2), (m, 2), (m,) with m = hi − lo."""
    lo, hi = _span(spec, lo, hi)
    keep = None
    if spec.starts in ("s_set", "guarded") and spec.start is None and spec.scenario is None:
        if kernel is None and tensors is None:
            raise PeJaxError(f"starts '{spec.starts}' are decided by the kernel: give the map tensors")
        keep = _s_set_filter(kernel or kernel_setup(geom, tensors, spec), guarded=spec.starts == "guarded")
    fixed = None
    if spec.start is not None:
        fixed = check_fixed_start(geom, spec)
    elif spec.scenario is not None:
        sc = geom.spec.scenario(spec.scenario)
        fixed = (np.asarray(sc.evader, dtype=np.float64), np.asarray(sc.pursuer, dtype=np.float64))
    Es, Ps, hs = [], [], []
    for b in range(lo // START_BLOCK, -(-hi // START_BLOCK)):
        rng = block_rng(spec.seed, b)
        if fixed is not None:
            E, P = np.tile(fixed[0], (START_BLOCK, 1)), np.tile(fixed[1], (START_BLOCK, 1))
        elif spec.starts == "eq31":
            E, P = eq31_starts(geom, START_BLOCK, spec.vp, spec.ve, rng)
        elif keep is not None:
            E, P = _starts_in_s(geom, START_BLOCK, rng, keep)
        else:
            E, P = random_starts(geom, START_BLOCK, rng)
        h = rng.uniform(0, 2 * np.pi, size=START_BLOCK)
        a, z = max(lo - b * START_BLOCK, 0), min(hi - b * START_BLOCK, START_BLOCK)
        Es.append(E[a:z])
        Ps.append(P[a:z])
        hs.append(h[a:z])
    return np.concatenate(Es), np.concatenate(Ps), np.concatenate(hs)


def start_states(geom: MapGeometry, spec: RunSpec, tensors: MapTensors | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The (E, P) start of every trajectory of the run (:func:`run_starts`). → (n, 2), (n, 2)"""
    return run_starts(geom, spec, tensors=tensors)[:2]


@partial(jax.jit, static_argnums=0)
def _starts_in_s_batch(cfg, prm, t, E, P):
    """K.start_evaluations of (n, 2) arrays E, P: (start_in_s, start_guarded), jitted once per
    configuration, for every run and chunk."""
    return K.start_evaluations(cfg, prm, t, E, P)[:2]


def _s_set_filter(kernel, guarded: bool = False):
    """(E, P) arrays → bool array: P ∈ S(E, P) (``guarded``: also the exact eq. 3.1 guard), by the
    kernel set up as :func:`kernel_setup` returns it."""
    t, cfg, prm, dtype = kernel
    return lambda E, P: np.asarray(_starts_in_s_batch(cfg, prm, t, E.astype(dtype), P.astype(dtype))[int(guarded)])


def _starts_in_s(geom: MapGeometry, n: int, rng: np.random.Generator, keep) -> tuple[np.ndarray, np.ndarray]:
    """n pairs of :func:`random_starts` (from ``rng``) with ``keep(E, P)``, in the order drawn."""
    E, P = np.empty((0, 2)), np.empty((0, 2))
    for _ in range(100):
        e, p = random_starts(geom, n, rng)
        ok = keep(e, p)
        E, P = np.vstack([E, e[ok]]), np.vstack([P, p[ok]])
        if len(E) >= n:
            return E[:n], P[:n]
    raise PeJaxError(f"could not draw {n} start states with the pursuer in its (guarded) S set in "
                     f"'{geom.spec.name}' ({len(E)} found in {100 * n} tries)")


def kernel_setup(geom: MapGeometry, tensors: MapTensors, spec: RunSpec, on_field_progress=None):
    """Device tensors, SimConfig and SimParams for a run (the field built first if the mode needs it)."""
    if spec.geodesic == "field":
        tensors = with_field(geom, tensors, on_field_progress)
        if spec.guard == "eq31":
            tensors = with_guard_field(geom, tensors, on_field_progress)
    else:  # the exact mode's ground truth sweeps every vertex against every wall
        tensors = tensors.without_reflex_tiles()
    t = PT.to_device(tensors)
    dtype = np.asarray(t.reflex_xy).dtype if t.reflex_xy.size else np.float32
    for w in spec.waypoints:
        geom.spec.require_inside(np.asarray(w, dtype=float), "waypoint")
    prm = spec.kernel_params(geom.spec.tol.scale, dtype)
    cfg = spec.kernel_config(t, prm)
    return t, cfg, prm, dtype


def time_batch(geom: MapGeometry, tensors: MapTensors, spec: RunSpec, E0, P0, keys, repeats: int = 3,
               one_if_first_over: float | None = None):
    """Time the kernel on one batch: the first call (compilation included), then the median of
    ``repeats`` more (only one where the first took over ``one_if_first_over`` s). E0, P0 (B, 2),
    keys (B,). → (median run s, first call s, device tensors, float dtype, median s of the run's
    start accounting alone: K.start_batch, which with the guard holds the exact eq. 3.1 guard at
    t = 0); for benchmarks. With several devices a batch of a multiple of their count is sharded
    over them, as :func:`run` shards."""
    import time

    t, cfg, prm, dtype = kernel_setup(geom, tensors, spec)
    s0 = K.initial_state(np.asarray(E0).astype(dtype), np.asarray(P0).astype(dtype), np.zeros(len(E0), dtype))
    shard = batch_shardings(tensors=t)
    if shard is not None and len(E0) % len(shard[0].mesh.devices.flat) == 0:
        t, prm = jax.device_put((t, prm), shard[1])
        s0, keys = jax.device_put((s0, keys), shard[0])

    def timed():  # K.simulate_batch, its two programs timed apart: → (start s, whole s)
        t0 = time.perf_counter()
        started = jax.block_until_ready(K.start_batch(cfg, prm, t, s0))
        t1 = time.perf_counter()
        jax.block_until_ready(K.rollout_batch(cfg, prm, t, started, keys))
        return t1 - t0, time.perf_counter() - t0

    first = timed()[1]
    if one_if_first_over is not None and first > one_if_first_over:
        repeats = 1
    starts, runs = zip(*(timed() for _ in range(repeats)))
    return float(np.median(runs)), first, t, dtype, float(np.median(starts))


TRACE_COLUMNS = ("E_x", "E_y", "P_x", "P_y", "threat", "t_e", "t_pe", "s_empty", "slack")

#: Trajectories per batch of :func:`run` (its default ``chunk``): memory stays flat however large n is.
CHUNK = 4096
#: A run that reports progress within a chunk (:func:`run` with ``on_steps``) cuts each chunk's time
#: scan into about this many segments.
SEGMENTS = 16


@partial(jax.jit, static_argnums=0)
def _start_rows(cfg, prm, t, s0):
    """The step-0 trace rows of B started states (s0 fields (B, ...): pe_jax.kernel.start_batch): the
    kernel's trace begins after the first stride. Not S-empty (no step taken yet); the slack is P_0's
    start score."""
    return jax.vmap(lambda s: K.trace_row(cfg, prm, t, s))(s0)


@partial(jax.jit, static_argnums=(0, 2, 3))
def _noise(cfg, keys, dtype, length: int):
    """The per-step normals and uniforms that :func:`pe_jax.kernel.rollout` draws from each key
    (shape (steps,) each: the numbers depend on the horizon), zero-padded to ``length`` steps.
    → z (B, length), w (B, length)"""
    pad = (0, length - cfg.steps)
    return jax.vmap(lambda key: tuple(jnp.pad(x, pad) for x in K.step_noise(cfg, key, dtype)))(keys)


@partial(jax.jit, static_argnums=(0, 4))
def _segment(cfg, prm, t, s, length: int, z, w, first, last):
    """Steps first+1 … first+length of B started trajectories (s fields (B, ...), from
    pe_jax.kernel.start_batch; z, w (B, padded steps) from :func:`_noise`): the kernel's step in the
    kernel's scan, recording every stride-th state as :func:`pe_jax.kernel.rollout_with_noise` does
    (``first`` a multiple of the stride). Steps past ``last`` (padding) leave the state as it is. One
    compilation per configuration and length, whatever ``first`` and ``last``.
    → (state, Trace (B, length // stride) or None)"""
    ns = first + 1 + jnp.arange(length, dtype=jnp.int32)
    ok = ns <= last

    def one(s, z, w):
        xs = (jax.lax.dynamic_slice_in_dim(z, first, length), jax.lax.dynamic_slice_in_dim(w, first, length), ns, ok)

        def body(s, x):
            new = K.step(cfg, prm, t, s, *x[:3])
            return jax.tree_util.tree_map(lambda a, b: jnp.where(x[3], a, b), new, s), None

        def run_(s, xs):
            return jax.lax.scan(body, s, xs)[0]

        stride = cfg.trace_stride
        if not stride:
            return run_(s, xs), None
        blocks = jax.tree_util.tree_map(lambda x: x.reshape(length // stride, stride), xs)

        def block(s, b):
            s2 = run_(s, b)
            return s2, K.trace_row(cfg, prm, t, s2)

        return jax.lax.scan(block, s, blocks)

    return jax.vmap(one)(s, z, w)


def segment_length(steps: int, unit: int, segments: int) -> int:
    """Steps per segment when ``steps`` steps are scanned in about ``segments`` segments: a multiple
    of ``unit`` (the trace stride: segments begin on recorded steps), chosen among those giving
    between half and twice as many segments to waste the fewest padded steps in the last segment
    (none when they divide evenly), then the count nearest ``segments``."""
    unit = max(int(unit), 1)
    units = -(-int(steps) // unit)
    target = max(1, min(int(segments), units))
    best = (math.inf,)
    for j in range(max(1, units // (2 * target)), min(units, -(-2 * units // target)) + 1):
        L = j * unit
        k = -(-steps // L)
        if target / 2 <= k <= 2 * target:
            best = min(best, (k * L - steps, abs(k - target), L))
    return best[-1] if len(best) > 1 else unit * -(-units // target)


def _rollout_segments(cfg, prm, t, s0, keys, segments: int, on_segment=None):
    """:func:`pe_jax.kernel.simulate_batch`'s result with the time scan run in about ``segments``
    segments (``on_segment(steps done)`` after each, once the device has finished it): the same
    numbers, bit for bit (tests/test_progress.py): with a trace, the steps up to the last recorded
    one in recorded blocks, the rest (fewer than a stride) in an unrecorded segment of their own.
    → (final state, Trace (B, steps // stride) or None, step-0 rows or None)"""
    stride = cfg.trace_stride
    record = bool(stride) and cfg.steps >= stride
    blocked = (cfg.steps // stride) * stride if record else cfg.steps
    length = segment_length(blocked, stride if record else 1, segments)
    n_seg = -(-blocked // length)
    s = K.start_batch(cfg, prm, t, s0)
    z, w = _noise(cfg, keys, s.E.dtype, max(n_seg * length, cfg.steps))
    row0 = _start_rows(cfg, prm, t, s) if stride else None
    plain = cfg if not stride else dataclasses.replace(cfg, trace_stride=0)
    parts = []
    for k in range(n_seg):
        s, tr = _segment(cfg if record else plain, prm, t, s, length, z, w, k * length, blocked)
        if tr is not None:
            parts.append(tr)
        if on_segment is not None:
            jax.block_until_ready(s)
            on_segment(min((k + 1) * length, blocked))
    if blocked < cfg.steps:  # the steps after the last recorded one
        s, _ = _segment(plain, prm, t, s, cfg.steps - blocked, z, w, blocked, cfg.steps)
        if on_segment is not None:
            jax.block_until_ready(s)
            on_segment(cfg.steps)
    trace = None
    if stride:
        rows = cfg.steps // stride
        if parts:
            trace = jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs, axis=1)[:, :rows], *parts)
        else:  # the stride exceeds the horizon: no row after the start (as the kernel's trace)
            trace = jax.tree_util.tree_map(lambda x: jnp.zeros((x.shape[0], 0, *x.shape[1:]), x.dtype), row0)
    return s, trace, row0


#: Bytes of map tensors that sharding may copy to the other devices, all copies together: each
#: device holds a replica (on a CPU, in the same memory). office58's unguarded tensors (about 85 MB)
#: shard on 2 cores; its guarded ones (+164 MB of guard field: 1.04x for +343 MB peak RSS) and
#: office128's (a 174 MB distance field) run on one device (README, "Measured").
SHARD_REPLICA_BUDGET = 128 * 2**20


def tensor_bytes(t) -> int:
    """Bytes of the arrays of a pytree (the map tensors)."""
    return int(sum(x.nbytes if hasattr(x, "nbytes") else np.asarray(x).nbytes for x in jax.tree_util.tree_leaves(t)))


def batch_shardings(devices=None, tensors=None):
    """(batch, replicated) NamedShardings over a 1-D mesh ('traj',) of ``devices``, or None with
    fewer than two. Default: ``jax.devices()`` where the copies of ``tensors`` on all but one of them
    fit :data:`SHARD_REPLICA_BUDGET`, else one device."""
    if devices is None:
        devices = jax.devices()
        if tensors is not None and tensor_bytes(tensors) * (len(devices) - 1) > SHARD_REPLICA_BUDGET:
            return None
    devices = list(devices)
    if len(devices) < 2:
        return None
    mesh = Mesh(np.asarray(devices), ("traj",))
    return NamedSharding(mesh, PartitionSpec("traj")), NamedSharding(mesh, PartitionSpec())


def run(geom: MapGeometry, tensors: MapTensors, spec: RunSpec, chunk: int = CHUNK,
        on_progress: Callable[[int, int], None] | None = None, traces: dict | None = None, *,
        lo: int = 0, hi: int | None = None, pad_to: int | None = None, devices=None,
        segments: int | None = None, on_steps: Callable[[int, int], None] | None = None) -> dict[str, np.ndarray]:
    """Simulate trajectories [lo, hi) (default: all ``spec.n``) in batches of ``chunk``; returns the
    per-trajectory columns of RESULT_COLUMNS (hi − lo rows). With ``spec.trace_stride`` = k the dict
    ``traces`` (if given) receives (hi − lo, 1 + steps // k) arrays of TRACE_COLUMNS and "step":
    the start state (step 0: not S-empty, the slack P_0's start score) and the state after steps k,
    2k, … (the kernel's trace).

    A trajectory's start (:func:`run_starts`) and key (``fold_in(key(seed), index)``) depend on its
    index alone, so any split of [0, n) into parts gives, concatenated, the rows of the whole run.
    ``pad_to``: a batch shorter than this is padded to it (copies of its last trajectory, dropped
    afterwards), so every batch of a split run has one shape and compiles once. With several devices
    (``devices``; default :func:`batch_shardings`'s) each batch is sharded over them along the trajectory
    axis (a 1-D mesh; padded to a multiple of the device count); one device or many, the numbers are the same.
    ``on_progress(done, total)`` counts trajectories of [lo, hi), after each chunk.

    ``segments``: run each chunk's time scan in about this many segments (:func:`segment_length`),
    so that ``on_steps(done, total)`` (trajectory-steps of (hi − lo)·steps) is called within a chunk,
    after each segment; the numbers are those of the whole scan, bit for bit. Default: one segment
    (the kernel's :func:`~pe_jax.kernel.simulate_batch`), or :data:`SEGMENTS` with ``on_steps``."""
    spec.validate()
    lo, hi = _span(spec, lo, hi)
    if chunk < 1:
        raise PeJaxError(f"chunk must be at least 1, got {chunk}")
    if segments is None:
        segments = SEGMENTS if on_steps is not None else 1
    if int(segments) != segments or segments < 1:
        raise PeJaxError(f"segments must be a whole number of at least 1, got {segments}")
    kernel = kernel_setup(geom, tensors, spec)
    t, cfg, prm, dtype = kernel
    E0, P0, heading0 = run_starts(geom, spec, lo, hi, kernel=kernel)
    shard = batch_shardings(devices, tensors=t)
    ndev = 1
    if shard is not None:
        ndev = len(shard[0].mesh.devices.flat)
        t, prm = jax.device_put((t, prm), shard[1])
    base = jax.random.key(spec.seed)
    out: dict[str, list] = {c: [] for c in RESULT_COLUMNS}
    tr: dict[str, list] = {c: [] for c in TRACE_COLUMNS}
    total_steps = (hi - lo) * spec.steps
    for start in range(lo, hi, chunk):
        idx = np.arange(start, min(start + chunk, hi))  # trajectory indices
        m = len(idx)
        size = -(-max(m, pad_to or 0) // ndev) * ndev
        j = np.concatenate([idx - lo, np.full(size - m, idx[-1] - lo)])  # rows of E0, P0, heading0
        # per-trajectory keys from the trajectory index: chunking does not change the numbers
        keys = jax.vmap(lambda i: jax.random.fold_in(base, i))(j + lo)
        s0 = K.initial_state(E0[j].astype(dtype), P0[j].astype(dtype), heading0[j].astype(dtype))
        if shard is not None:
            s0, keys = jax.device_put((s0, keys), shard[0])
        done = (start - lo) * spec.steps

        def segment_done(k, done=done, m=m):
            if on_steps is not None:
                on_steps(done + m * k, total_steps)

        if segments == 1:
            s0 = K.start_batch(cfg, prm, t, s0)
            final, trace = K.rollout_batch(cfg, prm, t, s0, keys)
            row0 = _start_rows(cfg, prm, t, s0) if cfg.trace_stride else None
            segment_done(spec.steps)
        else:
            final, trace, row0 = _rollout_segments(cfg, prm, t, s0, keys, segments, segment_done)
        final = jax.tree_util.tree_map(lambda x: np.asarray(x)[:m], jax.device_get(final))
        if trace is not None:
            # the start state first (the kernel's trace begins after the first stride)
            trace = jax.tree_util.tree_map(lambda r, x: np.concatenate([np.asarray(r)[:m, None], np.asarray(x)[:m]], 1),
                                           jax.device_get(row0), jax.device_get(trace))
            for c, arr in zip(TRACE_COLUMNS, (trace.E[..., 0], trace.E[..., 1], trace.P[..., 0], trace.P[..., 1],
                                               trace.threat, trace.t_e, trace.t_pe, trace.s_empty, trace.slack)):
                tr[c].append(arr)
        for c in ("escaped", "escape_step", "los_lost_step", "first_s_empty_step", "s_empty_steps", "min_slack",
                  "start_in_s", "start_guarded", "escape_region", "in_s_before_escape", "slack_before_escape"):
            out[c].append(getattr(final, c))
        for c, names in CODED_COLUMNS.items():
            out[c].append(np.array(("",) + names)[getattr(final, c)])
        out["E_x"].append(final.E[:, 0])
        out["E_y"].append(final.E[:, 1])
        out["P_x"].append(final.P[:, 0])
        out["P_y"].append(final.P[:, 1])
        r = idx - lo
        for c, arr in (("E0_x", E0[r, 0]), ("E0_y", E0[r, 1]), ("P0_x", P0[r, 0]), ("P0_y", P0[r, 1])):
            out[c].append(arr)
        if on_progress is not None:
            on_progress(int(idx[-1]) + 1 - lo, hi - lo)
    if traces is not None and spec.trace_stride:
        traces.update({c: np.concatenate(v) for c, v in tr.items()})
        rows = traces["E_x"].shape[1]
        traces["step"] = np.tile(spec.trace_stride * np.arange(rows, dtype=np.int64), (hi - lo, 1))
    return {c: np.concatenate(v) for c, v in out.items()}
