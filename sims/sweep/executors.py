"""Where a sweep's simulations run: in this process (``--executor local``) or on a Dask cluster
(``--executor dask``, dask.distributed).

A sweep (:func:`sims.sweep.run.run_sweep`) is cut into tasks:

- per ratio one **tensors** task: build or load the map tensors for (vp, ve) through
  :func:`pe_jax.simulate.cached_tensors` in the cache directory ($PE_JAX_CACHE) and return only the
  artifact's address (its file name: the map's name and a hash of the map's SHA-256 with every build
  parameter) and a few numbers;
- per (ratio, policy pair, trajectory chunk [lo, hi)) one **chunk** task, depending on its ratio's
  tensors task: load the artifact by that address (once per worker process: a per-process memo keeps
  the loaded geometry and tensors) and simulate trajectories [lo, hi) with
  :func:`pe_jax.simulate.run`. Its result is a dict of NumPy columns.

The driver never ships tensors: a task carries the map's reference (an absolute file path or a bundled
map's name) and SHA-256, which the worker checks, and the ratio. A trajectory's start state and key
depend on the seed and its index alone (:func:`pe_jax.simulate.run_starts`, ``fold_in``), and both
executors simulate the same batches (:attr:`SweepJob.pad_to`), so the concatenated chunks are the
table the local executor writes, bit for bit.

Dask handles the rest: a worker that dies takes its running tasks and the results it holds with it,
and the scheduler reruns them elsewhere (up to ``distributed.scheduler.allowed-failures`` deaths per
task); tasks that raise are retried twice.

JAX (through :mod:`pe_jax.simulate`) and Dask are imported inside the functions that run or submit
simulations, not with this module: the command line's parser, a local sweep (no Dask) and the driver's
checks do without them.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import socket
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

import pe_jax
import precompute
from pe_jax.spec import RunSpec
from precompute.build import cached_geometry
from precompute.errors import PeJaxError
from precompute.machine import usable_cores
from sims.maps import bundled_map_path, bundled_maps, resolve_map
from sims.sweep.plan import ratio_key

#: Default trajectories per chunk task (and per kernel batch of the local executor).
DEFAULT_CHUNK = 4096
#: Seconds to wait for a scheduler to answer, and for a first worker to join it.
CONNECT_TIMEOUT = 10.0
WORKER_TIMEOUT = 120.0
#: Retries of a task that raised (a worker's death is counted apart, by allowed-failures).
RETRIES = 2


@dataclass(frozen=True)
class SweepJob:
    """What every task of a sweep needs: small, picklable, the same for every task. ``run`` holds the
    run settings of every point (its vp = ve, Vp/Ve 1, and its policy pair are placeholders: a point's
    own are set by :meth:`spec`)."""

    map_ref: str  # an absolute map file path or a bundled map's name: what a worker loads
    map_name: str
    map_sha256: str
    run: RunSpec
    chunk: int
    x64: bool
    pe_jax_version: str
    jax_version: str
    source: str = ""  # source_fingerprint() of the driver ("": not checked)

    @property
    def field(self) -> bool:
        return self.run.geodesic == "field"

    @property
    def pad_to(self) -> int | None:
        """Batch shape of a split point: every chunk padded to ``chunk`` (one compile per worker)."""
        return self.chunk if self.run.n > self.chunk else None

    def chunks(self) -> list[tuple[int, int]]:
        """[lo, hi) of every chunk of a point, in trajectory order."""
        n = self.run.n
        return [(lo, min(lo + self.chunk, n)) for lo in range(0, n, self.chunk)]

    def spec(self, r: float, evader: str, pursuer: str) -> RunSpec:
        """The run of point (r, evader, pursuer): vp = r·ve and the pair, every other setting the sweep's."""
        return self.run.replace(vp=r * self.run.ve, evader=evader, pursuer=pursuer)

    def token(self) -> str:
        """A short hash of the job: task keys of two sweeps never collide on a shared scheduler."""
        return hashlib.sha256(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:12]


def map_reference(map_arg, geom) -> str:
    """What a worker loads the sweep's map from: the absolute path of its file, or a bundled map's name."""
    if isinstance(map_arg, (str, Path)):
        p = Path(map_arg)
        if p.is_file():
            return str(p.resolve())
        if str(map_arg) in bundled_maps():
            return str(map_arg)
    src = Path(geom.spec.source)
    if src.is_file():
        if geom.spec.name in bundled_maps() and src.resolve() == bundled_map_path(geom.spec.name).resolve():
            return geom.spec.name
        return str(src.resolve())
    raise PeJaxError(f"the dask executor needs the map as a file or a bundled map's name (workers load it "
                     f"themselves); map '{geom.spec.name}' came from {geom.spec.source}")


def make_executor(executor="local", scheduler: str | None = None, workers: int | None = None):
    """The executor ``pe-jax sweep --executor`` names (not started yet: enter it with ``with``), or
    ``executor`` itself when it is one already."""
    if not isinstance(executor, str):
        if scheduler is not None or workers is not None:
            raise PeJaxError("scheduler and workers apply to executor='dask', not to an executor object")
        return executor
    if executor == "local":
        if scheduler is not None or workers is not None:
            raise PeJaxError(f"--{'scheduler' if scheduler is not None else 'workers'} applies to the dask "
                             "executor: add --executor dask")
        return LocalExecutor()
    if executor == "dask":
        return DaskExecutor(scheduler=scheduler, workers=workers)
    raise PeJaxError(f"unknown executor '{executor}' (known: local, dask)")


# ----------------------------------------------------------------------------------------------
# events: what an executor tells the sweep


@dataclass
class TensorsReady:
    ratio: float
    seconds: float  # building or loading them, where it ran
    empty_borders: int
    spacing: float | None


@dataclass
class PointDone:
    ratio: float
    evader: str
    pursuer: str
    results: dict  # the point's columns (pe_jax.simulate.RESULT_COLUMNS), n rows in trajectory order
    seconds: float  # simulation seconds, summed over its chunks


# ----------------------------------------------------------------------------------------------
# the local executor


class LocalExecutor:
    """Every point in this process, one :func:`pe_jax.simulate.run` call per point (batches of
    ``job.chunk`` trajectories, sharded over the local devices when there are several)."""

    kind = "local"

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None

    def environment(self) -> dict:
        return _environment()

    def describe(self) -> dict:
        import jax

        return {"kind": self.kind, "devices": len(jax.devices())}

    def execute(self, geom, job: SweepJob, todo: list, status: Callable[[str], None] = lambda s: None,
                on_chunk: Callable[[int, int], None] = lambda done, total: None) -> Iterator:
        from pe_jax import simulate as S

        per_point = len(job.chunks())
        total = len(todo) * per_point
        done = 0
        for r in dict.fromkeys(r for r, _, _ in todo):
            status(f"Vp/Ve = {ratio_key(r)}: Ω-borders and tensors")
            t0 = time.perf_counter()
            tensors, meta = S.cached_tensors(geom, r * job.run.ve, job.run.ve, field=job.field,
                                             on_stage=lambda s, r=r: status(f"Vp/Ve = {ratio_key(r)}: {s}"))
            yield TensorsReady(r, time.perf_counter() - t0, int(meta.get("empty_borders", 0)), meta.get("spacing"))
            for rr, e, p in todo:
                if rr != r:
                    continue
                status(f"Vp/Ve = {ratio_key(r)}: {e} vs {p}")
                t0 = time.perf_counter()
                base = done

                def progress(k, m):
                    on_chunk(base + -(-k // job.chunk), total)

                results = S.run(geom, tensors, job.spec(r, e, p), chunk=job.chunk, pad_to=job.pad_to,
                                on_progress=progress)
                done += per_point
                yield PointDone(r, e, p, results, time.perf_counter() - t0)


# ----------------------------------------------------------------------------------------------
# the Dask executor


class DaskExecutor:
    """Tasks on a Dask cluster: the one at ``scheduler`` (an address such as tcp://host:8786), or a
    LocalCluster of ``workers`` spawned processes started here (and closed at the end), or the given
    ``client``'s (left open)."""

    kind = "dask"

    def __init__(self, scheduler: str | None = None, workers: int | None = None, client=None,
                 connect_timeout: float = CONNECT_TIMEOUT, worker_timeout: float = WORKER_TIMEOUT):
        if scheduler is not None and workers is not None:
            raise PeJaxError("--workers starts a local Dask cluster; with --scheduler the cluster's own workers "
                             "run the tasks (give one of them)")
        if workers is not None and (int(workers) != workers or workers < 1):
            raise PeJaxError(f"--workers must be a whole number of at least 1, got {workers}")
        self.scheduler = scheduler
        self.workers = None if workers is None else int(workers)
        self.client = client
        self.cluster = None
        self._owns = client is None
        self._config = None
        self.connect_timeout = connect_timeout
        self.worker_timeout = worker_timeout
        self.tasks = 0

    # -- starting and stopping

    def __enter__(self):
        if self.client is not None:
            return self
        import dask
        from distributed import Client, LocalCluster

        try:
            if self.scheduler is not None:
                try:
                    self.client = Client(self.scheduler, timeout=f"{self.connect_timeout}s")
                except (OSError, TimeoutError, ValueError) as e:
                    raise PeJaxError(f"cannot reach the Dask scheduler at {self.scheduler} within "
                                     f"{self.connect_timeout:g} s ({type(e).__name__}: {e}); is `dask scheduler` "
                                     "running there, at tcp://HOST:PORT? See docs/cluster.md") from None
            else:
                n = self.workers or default_workers()
                self.workers = n
                # spawned, never forked: a forked JAX runtime deadlocks (spawn is distributed's default;
                # set here so that a user's config cannot change it), also for a restarted worker
                self._config = dask.config.set({"distributed.worker.multiprocessing-method": "spawn"})
                self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                            dashboard_address=None, silence_logs=logging.ERROR,
                                            env=worker_environ())
                self.client = Client(self.cluster)
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        if self._owns:
            if self.client is not None:
                self.client.close()
                self.client = None
            if self.cluster is not None:
                self.cluster.close()
                self.cluster = None
        if self._config is not None:
            self._config.__exit__(None, None, None)
            self._config = None

    # -- what runs where

    def environment(self) -> dict:
        """The workers' versions, backend and float width (they must agree with each other)."""
        try:
            self.client.wait_for_workers(1, timeout=self.worker_timeout)
        except TimeoutError:
            raise PeJaxError(f"no Dask worker joined the scheduler at {self._address()} within "
                             f"{self.worker_timeout:g} s; start some with: dask worker {self._address()} "
                             "(docs/cluster.md)") from None
        envs = self.client.run(_environment)
        kinds = {json.dumps(v, sort_keys=True) for v in envs.values()}
        if len(kinds) > 1:
            lines = "; ".join(f"{w}: {v}" for w, v in envs.items())
            raise PeJaxError(f"the Dask workers differ in pe-jax source or version, JAX version, backend or float "
                             f"width ({lines}); a sweep's numbers must not depend on which worker ran a task")
        return next(iter(envs.values()))

    def _address(self) -> str:
        if self.scheduler is not None:
            return self.scheduler
        return self.client.scheduler.address if self.client is not None else "?"

    def describe(self) -> dict:
        threads = self.client.nthreads() if self.client is not None else {}
        return {"kind": self.kind, "scheduler": self.scheduler, "local_cluster": self.cluster is not None,
                "workers": len(threads), "threads": sum(threads.values()), "tasks": self.tasks}

    # -- the sweep

    def execute(self, geom, job: SweepJob, todo: list, status: Callable[[str], None] = lambda s: None,
                on_chunk: Callable[[int, int], None] = lambda done, total: None) -> Iterator:
        from distributed import as_completed

        client = self.client
        token = job.token()
        chunks = job.chunks()
        tensor_futs, chunk_futs, info = {}, [], {}
        # submitted ratio by ratio, point by point: the scheduler runs earlier submissions first, so
        # points finish (and are written) roughly in order
        for r in dict.fromkeys(r for r, _, _ in todo):
            f = client.submit(tensors_task, job, r, key=f"pe-jax-tensors-{token}-{ratio_key(r)}", retries=RETRIES)
            tensor_futs[r] = f
            info[f.key] = ("tensors", r)
            for rr, e, p in todo:
                if rr != r:
                    continue
                for lo, hi in chunks:
                    f = client.submit(chunk_task, job, tensor_futs[r], r, e, p, lo, hi, retries=RETRIES,
                                      key=f"pe-jax-chunk-{token}-{ratio_key(r)}-{e}-{p}-{lo}")
                    chunk_futs.append(f)
                    info[f.key] = ("chunk", (r, e, p), lo)
        self.tasks = len(tensor_futs) + len(chunk_futs)
        total = len(chunk_futs)
        done = 0
        parts: dict[tuple, dict] = {}
        status(f"{total} chunk tasks on {len(client.nthreads())} Dask workers")
        ac = as_completed([*tensor_futs.values(), *chunk_futs], with_results=True)
        try:
            for fut, res in ac:
                kind = info[fut.key]
                if kind[0] == "tensors":
                    yield TensorsReady(kind[1], res["seconds"], res["empty_borders"], res["spacing"])
                    continue
                point, lo = kind[1], kind[2]
                parts.setdefault(point, {})[lo] = res
                fut.release()  # the driver has the columns: the worker may drop them
                done += 1
                on_chunk(done, total)
                if len(parts[point]) == len(chunks):
                    got = parts.pop(point)
                    cols = {c: np.concatenate([got[lo]["columns"][c] for lo, _ in chunks]) for c in got[0]["columns"]}
                    yield PointDone(*point, cols, sum(g["seconds"] for g in got.values()))
        finally:
            client.cancel([f for f in [*tensor_futs.values(), *chunk_futs] if not f.done()])
            for f in tensor_futs.values():
                f.release()


def default_workers() -> int:
    """Worker processes of a LocalCluster without --workers: one per CPU core this process may use."""
    return usable_cores()


def worker_environ() -> dict:
    """Environment for the workers of a LocalCluster: the same tensor cache and JAX settings."""
    import jax

    from pe_jax.simulate import cache_dir

    env = {"PE_JAX_CACHE": str(cache_dir().resolve()),
           "JAX_ENABLE_X64": "1" if jax.config.jax_enable_x64 else "0"}
    for name in ("XLA_FLAGS", "JAX_PLATFORMS", "MPLBACKEND"):
        if os.environ.get(name):
            env[name] = os.environ[name]
    return env


# ----------------------------------------------------------------------------------------------
# what runs on a worker (module-level functions: tasks pickle by reference)


_SOURCE: list = []


def source_fingerprint() -> str:
    """SHA-256 (16 hex digits) of the pe_jax and precompute sources, read once per process (at first
    use): two processes with the same version string can still run different code (an editable
    install edited in between), and then their numbers differ."""
    if not _SOURCE:
        h = hashlib.sha256()
        for pkg in (pe_jax, precompute):
            root = Path(pkg.__file__).resolve().parent
            for f in sorted(root.rglob("*.py")):
                h.update(f.relative_to(root.parent).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
        _SOURCE.append(h.hexdigest()[:16])
    return _SOURCE[0]


def _environment() -> dict:
    import jax

    return {"pe_jax_version": pe_jax.__version__, "jax_version": jax.__version__, "source": source_fingerprint(),
            "backend": jax.default_backend(), "x64": bool(jax.config.jax_enable_x64)}


_LOCK = threading.Lock()
_GEOMS: OrderedDict = OrderedDict()  # map SHA-256 → MapGeometry
_TENSORS: OrderedDict = OrderedDict()  # artifact address → (MapTensors, meta)
_MEMO_SIZE = 4  # artifacts kept per process (a distance field is tens of MB)


def _where() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def version_mismatches(job: SweepJob, env: dict) -> list[str]:
    """What an environment (:func:`_environment`'s dict, a worker's) has that the sweep does not:
    pe-jax version and source hash, JAX version, float width. Empty when they agree."""
    want = {"pe_jax_version": job.pe_jax_version, "jax_version": job.jax_version, "x64": job.x64,
            "source": job.source or env["source"]}
    return [f"{k} {env[k]!r} (the sweep's: {v!r})" for k, v in want.items() if env[k] != v]


def _check(job: SweepJob) -> None:
    bad = version_mismatches(job, _environment())
    if bad:
        raise PeJaxError(f"worker {_where()} has {', '.join(bad)}; every worker needs the driver's pe-jax source and "
                         "version, JAX version and JAX_ENABLE_X64 (docs/cluster.md)")


def worker_geometry(job: SweepJob):
    """The sweep's MapGeometry in this process (built once), after checking the map's SHA-256."""
    with _LOCK:
        geom = _GEOMS.get(job.map_sha256)
        if geom is not None:
            _GEOMS.move_to_end(job.map_sha256)
            return geom
        _check(job)
        spec = resolve_map(job.map_ref)
        if spec.sha256 != job.map_sha256:
            raise PeJaxError(f"worker {_where()}: the map {job.map_ref} has SHA-256 {spec.sha256[:16]}…, the "
                             f"sweep's map '{job.map_name}' has {job.map_sha256[:16]}… (every worker needs the "
                             "same map file, docs/cluster.md)")
        geom = cached_geometry(spec)
        _GEOMS[job.map_sha256] = geom
        while len(_GEOMS) > 2:
            _GEOMS.popitem(last=False)
        return geom


def worker_tensors(job: SweepJob, r: float, address: str | None = None):
    """(MapTensors, meta, seconds, path) for ratio r in this process: from the memo, else through the
    cache directory (loaded, or built where the cache is not shared); ``seconds`` is 0 from the memo.
    ``address``: the artifact the tensors task named; a different one here means a different build and
    is refused."""
    from pe_jax import simulate as S

    geom = worker_geometry(job)
    path = S.tensors_cache_path(geom, r * job.run.ve, job.run.ve, field=job.field)
    if address is not None and path.name != address:
        raise PeJaxError(f"worker {_where()} addresses the tensors of Vp/Ve = {r} as {path.name}, the sweep as "
                         f"{address}: a different pe-jax version or float width")
    with _LOCK:
        hit = _TENSORS.get(path.name)
        if hit is not None:
            _TENSORS.move_to_end(path.name)
            return (*hit, 0.0, path)
        t0 = time.perf_counter()
        t, meta = S.cached_tensors(geom, r * job.run.ve, job.run.ve, field=job.field)
        _TENSORS[path.name] = (t, meta)
        while len(_TENSORS) > _MEMO_SIZE:
            _TENSORS.popitem(last=False)
        return t, meta, time.perf_counter() - t0, path


def tensors_task(job: SweepJob, r: float) -> dict:
    """Build or load ratio r's tensors in the cache directory; → their address and a few numbers."""
    _check(job)
    _, meta, seconds, path = worker_tensors(job, r)
    return {"address": path.name, "path": str(path), "seconds": seconds,
            "empty_borders": int(meta.get("empty_borders", 0)), "spacing": meta.get("spacing"), "worker": _where()}


def chunk_task(job: SweepJob, tensors: dict, r: float, evader: str, pursuer: str, lo: int, hi: int) -> dict:
    """Trajectories [lo, hi) of point (r, evader, pursuer); → {"columns": {name: array}, "seconds", "worker"}."""
    from pe_jax import simulate as S

    geom = worker_geometry(job)
    t, _, _, _ = worker_tensors(job, r, tensors["address"])
    t0 = time.perf_counter()
    cols = S.run(geom, t, job.spec(r, evader, pursuer), chunk=job.chunk, lo=lo, hi=hi, pad_to=job.pad_to)
    return {"columns": cols, "seconds": time.perf_counter() - t0, "worker": _where()}
