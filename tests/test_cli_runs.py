"""`pe-jax simulate` and `pe-jax figures` through the command line (pe_jax_cli.main): refusing to
overwrite without --force, fixed starts (--start), eq. 3.1 starts (--starts eq31), the waypoints evader
and the trace stride.

Two kernel configurations, each compiled once: the random-walk runs (spike, random_walk vs static,
N = 128, T = 60, no traces: the configuration of tests/test_sweep.py's CHEAP pair, so a run of both
files compiles it once) and one traced waypoints run (the module fixture ``traced``), which the trace,
figures and refusal tests share. The runs themselves take well under a second.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest
from helpers import geometry

import pe_jax.simulate as S
from pe_jax.spec import RunSpec
from pe_jax_cli import main
from precompute.omega import compute_omega
from precompute.starts import escapes_at_once
from sims.reference import Reference

N, T, K = 128, 60, 7  # 60 is not a multiple of 7: traces hold 1 + 60 // 7 = 9 rows per trajectory
VP, VE = 1.5, 1.0
SPIKE = ["spike", "--vp", str(VP), "--ve", str(VE), "-n", str(N), "--steps", str(T), "--pursuer", "static"]
# the waypoints run: a static pursuer at (0, 0) on spike, the evader from (−2.2, 0) through (2, 0) to (0, 3)
# in steps of Ve·Δt = 0.2, all below the spike, in the pursuer's view; traces every K steps
WP_N, WP_DT = N, 0.2  # N identical trajectories: the forced run below has as many
WAYPOINTS = ["spike", "--vp", str(VP), "--ve", str(VE), "--dt", str(WP_DT), "-n", str(WP_N), "--steps", str(T),
             "--trace-stride", str(K), "--evader", "waypoints", "--pursuer", "static", "--waypoints", "2,0 0,3",
             "--start=-2.2,0,0,0"]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def simulate(*args) -> int:
    return main(["simulate", *SPIKE, *args])


def _table(path) -> dict:
    return {k: np.asarray(v) for k, v in pq.read_table(path).to_pydict().items()}


def _snapshot(d):
    """name → (bytes, mtime_ns) of every file in d."""
    return {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(d.iterdir())}


def _one_line_error(capsys, *needles) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("pe-jax: error: "), err
    for s in needles:
        assert s in lines[0], (s, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def traced(tmp_path_factory):
    """The waypoints run (WAYPOINTS), with traces every K steps."""
    out = tmp_path_factory.mktemp("cli") / "traced"
    assert main(["simulate", *WAYPOINTS, "-o", str(out)]) == 0
    return out


# ----------------------------------------------------------------------------------------------
# refusing to overwrite


def test_simulate_refuses_existing_outputs_without_force(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "trajectories.parquet").write_bytes(b"old table")
    assert simulate("-o", str(out)) == 2
    _one_line_error(capsys, str(out / "trajectories.parquet"), "--force")
    assert _snapshot(out).keys() == {"trajectories.parquet"}
    assert (out / "trajectories.parquet").read_bytes() == b"old table"  # nothing written

    (out / "trajectories.parquet").unlink()
    (out / "summary.json").write_text("old summary")  # the summary alone is protected too
    assert simulate("-o", str(out)) == 2
    _one_line_error(capsys, str(out / "summary.json"), "--force")
    assert _snapshot(out).keys() == {"summary.json"} and (out / "summary.json").read_text() == "old summary"

    (out / "trajectories.csv").write_text("old csv")  # --csv: the CSV table is the one checked
    (out / "summary.json").unlink()
    assert simulate("--csv", "-o", str(out)) == 2
    _one_line_error(capsys, str(out / "trajectories.csv"), "--force")
    assert _snapshot(out).keys() == {"trajectories.csv"}


def test_simulate_refuses_a_finished_run_and_changes_nothing(traced, tmp_path, capsys):
    out = tmp_path / "again"
    shutil.copytree(traced, out)
    before = _snapshot(out)
    assert simulate("-o", str(out)) == 2
    _one_line_error(capsys, str(out / "trajectories.parquet"), "--force")
    assert _snapshot(out) == before  # same files, same bytes, same mtimes


@pytest.fixture(scope="module")
def forced(traced, tmp_path_factory):
    """The traced run's directory overwritten with --force by a random-walk run (seed 5, no traces)."""
    out = tmp_path_factory.mktemp("cli") / "forced"
    shutil.copytree(traced, out)
    assert simulate("--seed", "5", "--force", "-o", str(out)) == 0
    return out


def test_simulate_force_overwrites(traced, forced):
    old, new = _table(traced / "trajectories.parquet"), _table(forced / "trajectories.parquet")
    assert len(old["escaped"]) == WP_N and len(new["escaped"]) == N
    assert len(set(new["E0_x"].tolist())) == N  # the new run's random starts, not the old fixed one
    summary = json.loads((forced / "summary.json").read_text())
    assert summary["seed"] == 5 and summary["parameters"]["trace_stride"] == 0
    assert summary["parameters"]["evader"] == "random_walk" and summary["n"] == N
    assert summary["escaped"] == int(new["escaped"].sum())


def test_simulate_force_leaves_no_stale_traces(forced, capsys):
    assert not (forced / "traces.parquet").exists() or main(["figures", str(forced)]) == 2


def test_figures_refuses_to_overwrite_without_force(traced, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(traced, run)
    assert main(["figures", str(run)]) == 0
    png = run / "threat_times.png"
    assert png.read_bytes()[:8] == PNG_MAGIC
    assert capsys.readouterr().out.strip() == f"wrote {png}"
    png.write_bytes(b"old picture")
    before = _snapshot(run)
    assert main(["figures", str(run)]) == 2
    _one_line_error(capsys, str(png), "--force")
    assert _snapshot(run) == before  # nothing written
    assert main(["figures", str(run), "--force"]) == 0
    assert png.read_bytes()[:8] == PNG_MAGIC and len(png.read_bytes()) > 1000


@pytest.mark.parametrize("extra", [["--snapshots", "0,5"], ["--gif"]], ids=["snapshots", "gif"])
def test_refused_figures_write_nothing(traced, tmp_path, capsys, extra):
    run = tmp_path / "run"
    shutil.copytree(traced, run)
    before = _snapshot(run)
    assert main(["figures", str(run), *extra]) == 2
    _one_line_error(capsys, "--trace-stride 1")
    assert _snapshot(run) == before


# ----------------------------------------------------------------------------------------------
# starts


def test_start_fixes_every_trajectory(tmp_path):
    out = tmp_path / "start"
    assert simulate("--start=5.5,3.0,4.5,-0.5", "-o", str(out)) == 0
    t = _table(out / "trajectories.parquet")
    assert t["trajectory"].tolist() == list(range(N))
    for col, v in (("E0_x", 5.5), ("E0_y", 3.0), ("P0_x", 4.5), ("P0_y", -0.5)):
        assert t[col].tolist() == [v] * N, col
    assert len({(x, y) for x, y in zip(t["E_x"], t["E_y"])}) > 1  # one start, each its own noise
    summary = json.loads((out / "summary.json").read_text())
    assert summary["parameters"]["start"] == [[5.5, 3.0], [4.5, -0.5]]


@pytest.mark.parametrize("start, why", [
    ("--start=5.5,3.0,4.5", "four finite numbers"),
    ("--start=5.5,3.0,4.5,nan", "four finite numbers"),
    ("--start=0.0,6.0,4.5,-0.5", "the evader's start"),  # inside the spike: outside W
    ("--start=5.5,3.0,8.0,0.0", "the pursuer's start"),
])
def test_bad_start_is_a_user_error(tmp_path, capsys, start, why):
    out = tmp_path / "bad"
    assert simulate(start, "-o", str(out)) == 2
    _one_line_error(capsys, why)
    assert not out.exists() or not any(out.iterdir())


def test_eq31_starts_cannot_escape_at_once(tmp_path):
    out = tmp_path / "eq31"
    assert simulate("--starts", "eq31", "--seed", "4", "-o", str(out)) == 0
    t = _table(out / "trajectories.parquet")
    E = np.stack([t["E0_x"], t["E0_y"]], -1)
    P = np.stack([t["P0_x"], t["P0_y"]], -1)
    geom = geometry("spike")
    assert len({tuple(e) for e in E}) == N  # drawn, not fixed
    assert not escapes_at_once(geom, E, P, VP, VE).any()
    assert geom.surveillance_holds_many(E, P).all()
    assert json.loads((out / "summary.json").read_text())["parameters"]["starts"] == "eq31"
    # the condition has teeth: random starts of the same seed include some that escape at once
    spec = RunSpec(vp=VP, ve=VE, n=N, steps=T, seed=4, starts="random")
    Er, Pr = S.start_states(geom, spec)
    assert escapes_at_once(geom, Er, Pr, VP, VE).any()
    np.testing.assert_array_equal(E, S.start_states(geom, spec.replace(starts="eq31"))[0])


def test_s_set_starts_put_the_pursuer_in_s(tmp_path):
    """--starts s_set: every start has P_0 ∈ S(E_0, P_0) by the kernel (the table's start_in_s) and by
    the reference; random starts of the same seed include some that are not; any split of the run
    draws the same starts."""
    out = tmp_path / "s_set"
    assert simulate("--starts", "s_set", "--seed", "4", "-o", str(out)) == 0
    t = _table(out / "trajectories.parquet")
    assert t["start_in_s"].all()
    E = np.stack([t["E0_x"], t["E0_y"]], -1)
    P = np.stack([t["P0_x"], t["P0_y"]], -1)
    assert len({tuple(e) for e in E}) == N  # drawn, not fixed
    geom = geometry("spike")
    spec = RunSpec(vp=VP, ve=VE, n=N, steps=T, seed=4, starts="s_set", pursuer="static")
    tensors, _ = S.cached_tensors(geom, VP, VE)
    ref = Reference(geom, compute_omega(geom, VP / VE), spec)
    agree = np.array([ref.start_in_s(e, p) for e, p in zip(E, P)])
    # float32 kernel against the float64 reference: a start within rounding of the S border may differ
    print(f"s_set starts: the reference agrees that P_0 ∈ S(E_0, P_0) on {agree.mean():.1%} of {N}")
    assert agree.mean() >= 0.98, agree.mean()
    Er, Pr = S.start_states(geom, spec.replace(starts="random"))
    assert not all(ref.start_in_s(e, p) for e, p in zip(Er[:32], Pr[:32]))  # the condition has teeth
    E2, P2, _ = S.run_starts(geom, spec, 100, N, tensors)
    np.testing.assert_array_equal(E2, E[100:])


# ----------------------------------------------------------------------------------------------
# traces and the waypoints evader


def test_traces_begin_with_the_start_state(traced):
    """Bug 8 of issue 13: traces.parquet had no step 0, so every curve began at t = stride·Δt."""
    from sims.figures import _trace_steps, _trace_times, load_traces

    out = traced  # WAYPOINTS, traced every K = 7 steps
    tr = {k: np.asarray(v) for k, v in pq.read_table(out / "traces.parquet").to_pydict().items()}
    assert tr["step"].tolist() == [0, 7, 14, 21, 28, 35, 42, 49, 56] * 128  # the start, then every 7th step
    start = tr["step"] == 0
    np.testing.assert_allclose(tr["time"][start], 0.0)
    np.testing.assert_allclose(np.stack([tr["E_x"], tr["E_y"]], -1)[start], [[-2.2, 0.0]] * 128, atol=1e-6)
    np.testing.assert_array_equal(np.stack([tr["P_x"], tr["P_y"]], -1)[start], np.zeros((128, 2)))
    assert not tr["s_empty"][start].any()  # no step taken yet
    # the most urgent threat at the start (the same for every trajectory): its t_e and t_pe finite, or none
    threat = tr["threat"][start]
    assert len(set(threat.tolist())) == 1
    has = threat >= 0
    assert np.isfinite(tr["t_e"][start][has]).all() and np.isinf(tr["t_e"][start][~has]).all()
    # figures reads them from t = 0
    loaded = load_traces(out / "traces.parquet")
    assert _trace_steps(loaded, 7)[0] == 0 and _trace_times(loaded, 0.2, 7)[0] == 0.0
    assert loaded["E_x"].shape == (128, 9)


def test_trace_stride_records_every_kth_step(traced):
    tr = _table(traced / "traces.parquet")
    assert set(tr) >= {"trajectory", "step", "time", "E_x", "E_y", "P_x", "P_y", "threat", "t_e", "t_pe"}
    m = 1 + T // K
    assert len(tr["step"]) == WP_N * m
    assert tr["trajectory"].tolist() == [i for i in range(WP_N) for _ in range(m)]
    assert tr["step"].tolist() == [K * j for j in range(m)] * WP_N  # 0 (the start), 7, ..., 56 (not 60)
    np.testing.assert_allclose(tr["time"], tr["step"] * WP_DT)
    # the positions are those of those steps: 4.2 / 0.2 = 21 steps to (2, 0), √13 / 0.2 ≈ 18.03 more to (0, 3)
    u = np.array([-2.0, 3.0]) / np.sqrt(13.0)

    def at_step(k):
        if k <= 21:
            return [-2.2 + WP_DT * k, 0.0]
        s = WP_DT * (k - 21)
        return [0.0, 3.0] if s >= np.sqrt(13.0) else (np.array([2.0, 0.0]) + s * u).tolist()

    E = np.stack([tr["E_x"], tr["E_y"]], -1)
    np.testing.assert_allclose(E, [at_step(k) for k in tr["step"]], atol=1e-4)
    np.testing.assert_array_equal(np.stack([tr["P_x"], tr["P_y"]], -1), np.zeros((WP_N * m, 2)))


def test_waypoints_evader_reaches_its_last_waypoint(traced):
    t = _table(traced / "trajectories.parquet")
    assert t["escaped"].tolist() == [False] * WP_N and t["escape_step"].tolist() == [-1] * WP_N
    np.testing.assert_allclose(np.stack([t["E_x"], t["E_y"]], -1), [[0.0, 3.0]] * WP_N, atol=1e-4)
    np.testing.assert_array_equal(np.stack([t["P_x"], t["P_y"]], -1), np.zeros((WP_N, 2)))  # static
    np.testing.assert_array_equal(np.stack([t["E0_x"], t["E0_y"]], -1), [[-2.2, 0.0]] * WP_N)
    # it passed through the first waypoint on the way (at step 21, a traced step)
    tr = _table(traced / "traces.parquet")
    np.testing.assert_allclose(np.stack([tr["E_x"], tr["E_y"]], -1)[tr["step"] == 21], [[2.0, 0.0]] * WP_N,
                               atol=1e-4)
    summary = json.loads((traced / "summary.json").read_text())
    assert summary["parameters"]["waypoints"] == [[2.0, 0.0], [0.0, 3.0]]
    assert summary["parameters"]["evader"] == "waypoints" and summary["escaped"] == 0
