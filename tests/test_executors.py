"""Sweep executors (sims/sweep/executors.py): chunked runs, local vs Dask tables, a killed worker, bad input.

Most sweeps here are l_shape, random_walk vs static (the cheapest pair to compile), N = 96, T = 20,
Vp/Ve ∈ {1.0, 2.0}. One local sweep is the reference; one LocalCluster of two spawned worker processes
serves every Dask test (each worker imports JAX and compiles the batch once: seconds). One sweep is the
case the identity must hold for beyond a static pursuer: spike at Vp = Ve, the adversary against the
S-set pursuer in field mode, where trajectories escape, S empties and both players move (one compile of
that pair here and one per worker: about 10 s each on idle cores).
"""

import argparse
import json
import os
import shutil
import signal
import sys

import cloudpickle
import numpy as np
import pyarrow.parquet as pq
import pytest
from distributed import WorkerPlugin

import pe_jax.simulate as S
from pe_jax.spec import RunSpec
from pe_jax_cli.sweep import add_parser
from precompute.errors import PeJaxError
from sims.sweep import executors as X
from sims.sweep import load_geometry, run_sweep, sweep_differences
from sims.sweep.tables import same_values

N, T = 96, 20
PAIR = ("random_walk", "static")
RATIOS = (1.0, 2.0)
#: the planning case: spike, adversary vs s_set, field geodesics, Vp/Ve = 1, 32 trajectories × 60 steps
HARD_MAP, HARD_PAIR, HARD_RATIOS, HARD_N, HARD_T = "spike", ("adversary", "s_set"), (1.0,), 32, 60

cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the kill plugin travels to the workers by value


def _sweep(out, **kw):
    return run_sweep("l_shape", list(kw.pop("ratios", RATIOS)), [PAIR], N, T, out, progress=False, plots=False, **kw)


def _assert_same_sweep(a, b):
    assert sweep_differences(a, b) == []
    assert sorted((a / "runs").rglob("*.parquet"))  # there were tables to compare


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    """The reference: the sweep with the local executor, in kernel batches of 16 trajectories."""
    out = tmp_path_factory.mktemp("executors") / "local"
    rows = _sweep(out, chunk=16)
    return out, rows


@pytest.fixture(scope="module")
def local_hard(tmp_path_factory):
    """The planning case's reference: the local executor in one kernel batch of 32."""
    out = tmp_path_factory.mktemp("executors") / "local-hard"
    return out, _hard_sweep(out, chunk=HARD_N)


def _hard_sweep(out, **kw):
    return run_sweep(HARD_MAP, list(HARD_RATIOS), [HARD_PAIR], HARD_N, HARD_T, out, geodesic="field", progress=False,
                     plots=False, **kw)


@pytest.fixture(scope="module")
def cluster():
    """A LocalCluster of two spawned workers, shared by the Dask tests (closed at the end)."""
    with X.DaskExecutor(workers=2) as ex:
        yield ex.client


# ----------------------------------------------------------------------------------------------
# in-process


def test_sweep_differences_sees_one_changed_value(local, tmp_path):
    """The comparison the identical-table tests rely on reports a single changed value."""
    import pyarrow as pa

    copy = tmp_path / "copy"
    shutil.copytree(local[0], copy)
    assert sweep_differences(local[0], copy) == []
    table = sorted((copy / "runs").rglob("*.parquet"))[0]
    tab = pq.read_table(table)
    steps = tab.column("escape_step").to_numpy().copy()
    steps[0] += 1
    pq.write_table(tab.set_column(tab.column_names.index("escape_step"), "escape_step", pa.array(steps)), table)
    assert sweep_differences(local[0], copy) == [f"{table.relative_to(copy)}: escape_step"]


def test_run_parts_are_the_whole_run():
    geom = load_geometry("l_shape")
    spec = RunSpec(vp=1.0, ve=1.0, dt=0.05, steps=T, n=48, seed=7, evader=PAIR[0], pursuer=PAIR[1])
    tensors, _ = S.cached_tensors(geom, spec.vp, spec.ve)
    whole = S.run(geom, tensors, spec, chunk=16)
    # uneven parts, short batches padded to 16: one kernel shape (one compile) for the whole test file
    parts = [S.run(geom, tensors, spec, lo=lo, hi=hi, chunk=16, pad_to=16) for lo, hi in ((0, 16), (16, 40), (40, 48))]
    for c in S.RESULT_COLUMNS:
        assert same_values(whole[c], np.concatenate([p[c] for p in parts])), c
    # starts: a trajectory's start depends on the seed and its index, not on n or the span drawn
    big = spec.replace(n=S.START_BLOCK + 40, starts="eq31")
    E, P, h = S.run_starts(geom, big)
    E2, P2, h2 = S.run_starts(geom, big, S.START_BLOCK - 3, S.START_BLOCK + 5)  # across a block border
    assert np.array_equal(E[S.START_BLOCK - 3: S.START_BLOCK + 5], E2) and np.array_equal(h[S.START_BLOCK - 3:][:8], h2)
    small = big.replace(n=10)
    assert np.array_equal(S.run_starts(geom, small)[1], P[:10])
    with pytest.raises(PeJaxError, match=r"\[40, 49\)"):
        S.run(geom, tensors, spec, lo=40, hi=49)


def test_bad_executor_arguments(tmp_path):
    with pytest.raises(PeJaxError, match="--scheduler applies to the dask executor"):
        X.make_executor("local", scheduler="tcp://h:8786")
    with pytest.raises(PeJaxError, match="--workers applies to the dask executor"):
        X.make_executor("local", workers=2)
    with pytest.raises(PeJaxError, match="unknown executor 'ray'"):
        X.make_executor("ray")
    with pytest.raises(PeJaxError, match="--workers must be a whole number of at least 1"):
        X.make_executor("dask", workers=0)
    with pytest.raises(PeJaxError, match="give one of them"):
        X.DaskExecutor(scheduler="tcp://h:8786", workers=2)
    with pytest.raises(PeJaxError, match="--chunk must be a whole number"):
        _sweep(tmp_path / "c", chunk=0)
    ex = X.DaskExecutor(scheduler="tcp://127.0.0.1:9", connect_timeout=1)  # the discard port: nobody listens
    with pytest.raises(PeJaxError, match=r"cannot reach the Dask scheduler at tcp://127\.0\.0\.1:9 within 1 s"):
        _sweep(tmp_path / "d", executor=ex)
    assert not (tmp_path / "d").exists()
    ap = argparse.ArgumentParser(prog="pe-jax")
    add_parser(ap.add_subparsers(dest="command", required=True))
    args = ap.parse_args(["sweep", "l_shape", "--ratios", "1", "-o", str(tmp_path / "e"), "--workers", "2"])
    with pytest.raises(PeJaxError, match="add --executor dask"):
        args.func(args)


def test_workers_check_the_map_and_versions(tmp_path, monkeypatch):
    geom = load_geometry("l_shape")
    assert X.map_reference("l_shape", geom) == "l_shape"
    path = tmp_path / "mine.geojson"
    shutil.copy(geom.spec.source, path)
    monkeypatch.chdir(tmp_path)
    assert X.map_reference("mine.geojson", geom) == str(path.resolve())  # workers get an absolute path
    from precompute.build import build_geometry
    from precompute.mapio import parse_map

    unsaved = build_geometry(parse_map(path.read_text(), name="unsaved"))
    with pytest.raises(PeJaxError, match="needs the map as a file"):
        X.map_reference(unsaved, unsaved)
    job = X.SweepJob(map_ref=str(path), map_name="l_shape", map_sha256="0" * 64,
                     run=RunSpec(vp=1.0, ve=1.0, n=N, steps=T), chunk=32, x64=bool(S.jax.config.jax_enable_x64),
                     pe_jax_version=S.pe_jax.__version__, jax_version=S.jax.__version__)
    # a point's run: the sweep's settings at vp = r·ve with the point's pair
    assert job.spec(2.5, *PAIR) == RunSpec(vp=2.5, ve=1.0, n=N, steps=T, evader=PAIR[0], pursuer=PAIR[1])
    with pytest.raises(PeJaxError, match="has SHA-256 .*every worker needs the same map file"):
        X.worker_geometry(job)
    with pytest.raises(PeJaxError, match="pe_jax_version '.*' \\(the sweep's: '0.0.0'\\)"):
        X.worker_geometry(X.SweepJob(**{**job.__dict__, "pe_jax_version": "0.0.0"}))
    # the same version string, other code (an editable install edited after the driver started)
    assert len(X.source_fingerprint()) == 16
    with pytest.raises(PeJaxError, match="source '[0-9a-f]{16}' \\(the sweep's: 'feedfeedfeedfeed'\\)"):
        X.worker_geometry(X.SweepJob(**{**job.__dict__, "source": "feed" * 4}))


# ----------------------------------------------------------------------------------------------
# on a Dask cluster


def test_dask_table_identical_to_local(local, cluster, tmp_path):
    out = tmp_path / "dask"
    rows = _sweep(out, executor=X.DaskExecutor(client=cluster), chunk=32)  # 3 chunk tasks per point
    assert rows == local[1]
    _assert_same_sweep(local[0], out)
    m = json.loads((out / "manifest.json").read_text())
    ex = m["invocations"][-1]["executor"]
    assert ex["kind"] == "dask" and ex["workers"] == 2 and ex["tasks"] == 2 + 2 * 3 and ex["chunk"] == 32
    assert m["params"] == json.loads((local[0] / "manifest.json").read_text())["params"]
    # a sweep started locally resumes on Dask: the finished points are kept, only the new ratio runs
    resumed = tmp_path / "resumed"
    shutil.copytree(local[0], resumed)
    rows = _sweep(resumed, ratios=(1.0, 1.5, 2.0), executor=X.DaskExecutor(client=cluster), chunk=32)
    last = json.loads((resumed / "manifest.json").read_text())["invocations"][-1]
    assert last["computed"] == 1 and last["skipped"] == 2 and [rows[0], rows[2]] == local[1]


@pytest.mark.slow  # 28 s; test_dask_table_identical_to_local covers the executor in CI
def test_dask_table_identical_to_local_s_set_field_adversary(local_hard, cluster, tmp_path):
    out = tmp_path / "dask-hard"
    rows = _hard_sweep(out, executor=X.DaskExecutor(client=cluster), chunk=16)  # 2 chunk tasks, batches of 16
    assert rows == local_hard[1]
    _assert_same_sweep(local_hard[0], out)
    ex = json.loads((out / "manifest.json").read_text())["invocations"][-1]["executor"]
    assert ex["kind"] == "dask" and ex["tasks"] == 1 + 2
    # not vacuous (measured: 7 of 32 escape, at 7 different steps; S-empty steps on 17, line of sight
    # lost on 2; most evaders and pursuers move more than 0.5)
    (table,) = sorted((out / "runs").rglob("*.parquet"))
    tab = pq.read_table(table).to_pydict()
    tab = {c: np.asarray(v) for c, v in tab.items()}
    moved_e = np.hypot(tab["E_x"] - tab["E0_x"], tab["E_y"] - tab["E0_y"])
    moved_p = np.hypot(tab["P_x"] - tab["P0_x"], tab["P_y"] - tab["P0_y"])
    print(rows, f"S-empty on {(tab['s_empty_steps'] > 0).sum()}, line of sight lost on "
          f"{(tab['los_lost_step'] >= 0).sum()}, moved > 0.5: {(moved_e > 0.5).sum()} evaders, "
          f"{(moved_p > 0.5).sum()} pursuers; escape steps {sorted(tab['escape_step'][tab['escaped']])}")
    assert rows[0]["evader"] == "adversary" and rows[0]["pursuer"] == "s_set"
    assert 0 < rows[0]["escaped"] < HARD_N and (tab["s_empty_steps"] > 0).sum() >= 5
    assert rows[0]["s_empty_rate"] > 0 and len(set(tab["escape_step"][tab["escaped"]])) >= 3
    assert (moved_e > 0.5).sum() >= HARD_N // 2 and (moved_p > 0.5).sum() >= HARD_N // 2


class KillOnce(WorkerPlugin):
    """Worker plugin: the first worker to start its second chunk task kills itself (SIGKILL) there,
    once for the whole cluster (the marker file); the nanny starts a fresh worker in its place."""

    name = "pe-jax-kill-once"

    def __init__(self, marker):
        self.marker = str(marker)
        self.started = 0

    def setup(self, worker):
        self.started = 0

    def transition(self, key, start, finish, **kwargs):
        if finish == "executing" and str(key).startswith("pe-jax-chunk-"):
            self.started += 1
            if self.started == 2:
                try:
                    os.close(os.open(self.marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
                except FileExistsError:
                    return
                os.kill(os.getpid(), signal.SIGKILL)


@pytest.mark.slow  # 30 s: a worker process killed mid-task (the Dask table test stays in CI)
def test_killed_worker_tasks_rerun(local, cluster, tmp_path):
    marker = tmp_path / "killed"
    before = set(cluster.run(os.getpid).values())
    cluster.register_plugin(KillOnce(marker))
    try:
        out = tmp_path / "dask"
        rows = _sweep(out, executor=X.DaskExecutor(client=cluster), chunk=24)  # 4 chunk tasks per point
    finally:
        cluster.unregister_worker_plugin(KillOnce.name)
    assert marker.exists()  # a worker died in the middle of the sweep ...
    cluster.wait_for_workers(2, timeout=60)
    assert set(cluster.run(os.getpid).values()) != before  # ... and the nanny replaced it
    assert rows == local[1]  # ... yet every point is complete, and the numbers are the local run's
    _assert_same_sweep(local[0], out)
