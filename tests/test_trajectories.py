"""sims.trajectories: which trajectories a picture shows, their paths from traces or from a rerun
(the same paths), the picture, the GeoJSON and per-step exports, and `pe-jax figures --trajectories
/ --geojson` (file names carry the trajectory numbers; nothing is overwritten without --force).

One kernel compilation: `pe-jax simulate` on zigzag4 (seed 5: two type-1 escapes, six trajectories
that keep surveillance), N = 8, T = 60, traced every step (the module fixture ``run``); the reruns
below rerun all N trajectories, one batch of the same shape through the same segmented scan, so
they compile nothing new.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest

from precompute.errors import PeJaxError

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
N, T = 8, 60
# tests/test_figures.py's kernel configuration (zigzag4, random walk vs the S-set pursuer, 16 headings,
# Vp/Ve = 1.2, Δt = 0.1, N = 8, T = 60, traced every step): in one session the two compile it once
ARGS = ["zigzag4", "--vp", "1.2", "--ve", "1", "--dt", "0.1", "-n", str(N), "--steps", str(T), "--headings", "16",
        "--seed", "5"]


def _results(kinds, steps, slack=None):
    """A results table of the given escape kinds ("" none) and escape steps."""
    kinds = np.array(kinds)
    return {"escaped": kinds != "", "escape_kind": kinds, "escape_step": np.array(steps),
            "min_slack": np.zeros(len(kinds)) if slack is None else np.array(slack, dtype=float)}


def _steps(traces) -> np.ndarray:
    """The traced steps (the traces' own "step" column; 1..T in traces that begin after the first step)."""
    m = traces["E_x"].shape[1]
    return np.asarray(traces["step"])[0] if "step" in traces else np.arange(1, m + 1)


def test_pick_shares_the_slots_among_the_outcomes():
    from sims.trajectories import outcomes, pick_trajectories

    res = _results(["type2", "", "type1", "type2", "", "type2", "", "type2"], [9, -1, 4, 3, -1, 30, -1, 12],
                   slack=[0, 0.5, 0, 0, -0.2, 0, 2.0, 0])
    assert outcomes(res).tolist() == ["type2", "none", "type1", "type2", "none", "type2", "none", "type2"]
    # round robin: type 2, type 1, none, type 2, none, ...; the quickest escape / the closest call first
    assert pick_trajectories(res, 3).tolist() == [3, 2, 4]
    assert pick_trajectories(res, 6).tolist() == [3, 7, 5, 2, 4, 6]
    assert pick_trajectories(res, 24).tolist() == [3, 0, 7, 5, 2, 4, 1, 6]  # all of them, grouped
    only = _results(["", "", ""], [-1, -1, -1], slack=[1.0, 0.1, 0.5])
    assert pick_trajectories(only, 2).tolist() == [1, 0]  # the closest call and the widest margin
    with pytest.raises(PeJaxError, match="1..24"):
        pick_trajectories(res, 0)


def test_parse_indices():
    from sims.trajectories import parse_indices

    assert parse_indices("3,17, 250") == [3, 17, 250]
    for bad in ("a,b", "3,3", "-1", ""):
        with pytest.raises(PeJaxError):
            parse_indices(bad)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """`pe-jax simulate` traced every step, and what figures reads back: results (ordered by
    trajectory), traces, the RunSpec, the geometry."""
    from pe_jax.spec import RunSpec
    from pe_jax_cli import main
    from precompute.build import build_geometry
    from sims.figures import _read_table, load_traces
    from sims.maps import resolve_map

    d = tmp_path_factory.mktemp("traj") / "run"
    assert main(["simulate", *ARGS, "--trace-stride", "1", "-o", str(d)]) == 0
    summary = json.loads((d / "summary.json").read_text())
    spec = RunSpec(**{k: (tuple(v) if k == "waypoints" else v) for k, v in summary["parameters"].items()})
    cols = _read_table(d / "trajectories.parquet")
    order = np.argsort(cols["trajectory"], kind="stable")
    results = {c: np.asarray(v)[order] for c, v in cols.items() if c != "trajectory"}
    return dict(dir=d, geom=build_geometry(resolve_map("zigzag4")), spec=spec, results=results,
                traces=load_traces(d / "traces.parquet"))


def test_a_rerun_draws_the_traced_paths(run):
    """Paths from the run's traces and from rerunning the trajectories (in the order asked) are the
    same and end at the escape; a strided trace keeps the escape point. (All N trajectories are
    rerun: one batch of the run's shape, whose compilation the simulate run made.)"""
    from sims.trajectories import outcomes, pick_trajectories, trajectory_paths

    geom, spec, res = run["geom"], run["spec"], run["results"]
    out = outcomes(res)
    assert {"type1", "none"} <= set(out)  # the fixture has a mix to pick from
    idx = pick_trajectories(res, 4)
    assert len(idx) == 4 and set(out[idx]) == {"type1", "none"}
    a = trajectory_paths(geom, res, idx, traces=run["traces"], spec=spec)
    order = np.r_[idx, np.setdiff1d(np.arange(N), idx)]  # not sorted
    b = trajectory_paths(geom, res, order, spec=spec)
    assert a.source == "traces" and b.source == "rerun" and a.stride == b.stride == 1
    np.testing.assert_array_equal(b.indices[:4], idx)
    for j, i in enumerate(idx):
        esc = res["escape_step"][i]
        last = esc if esc >= 0 else T
        np.testing.assert_array_equal(a.steps[j], np.arange(last + 1))
        np.testing.assert_array_equal(a.steps[j], b.steps[j])
        np.testing.assert_allclose(a.E[j], b.E[j], atol=1e-6)
        np.testing.assert_allclose(a.P[j], b.P[j], atol=1e-6)
        np.testing.assert_allclose(a.E[j][0], [res["E0_x"][i], res["E0_y"][i]])
        np.testing.assert_allclose(a.E[j][-1], [res["E_x"][i], res["E_y"][i]], atol=1e-6)
    # every 7th step traced (60 is no multiple of 7): the path still ends at the escape or step T
    steps = _steps(run["traces"])
    tr7 = {c: v[:, steps % 7 == 0] for c, v in run["traces"].items()}
    c = trajectory_paths(geom, res, idx, traces=tr7, spec=spec)
    assert c.stride == 7
    for j, i in enumerate(idx):
        np.testing.assert_allclose(c.E[j][-1], a.E[j][-1])
        assert c.steps[j][-1] == a.steps[j][-1] and (np.diff(c.steps[j]) <= 7).all()


def test_draw_and_export(run, tmp_path):
    from sims.trajectories import draw_trajectories, step_table, trajectory_paths, write_geojson

    geom, spec, res = run["geom"], run["spec"], run["results"]
    png = draw_trajectories(geom, res, tmp_path / "t.png", traces=run["traces"], spec=spec, max_trajectories=4)
    data = png.read_bytes()
    assert data[:8] == PNG_MAGIC and len(data) > 10_000
    with pytest.raises(PeJaxError, match="give the run's spec"):
        draw_trajectories(geom, res, tmp_path / "x.png")  # neither traces nor a spec to rerun
    idx = [int(np.flatnonzero(res["escaped"])[0]), int(np.flatnonzero(~res["escaped"])[0])]
    paths = trajectory_paths(geom, res, idx, traces=run["traces"], spec=spec)
    gj = json.loads(write_geojson(paths, tmp_path / "t.geojson").read_text())  # strict JSON: no NaN
    assert gj["type"] == "FeatureCollection" and len(gj["features"]) == 4
    meta = gj["metadata"]
    assert meta["map_sha256"] == geom.spec.sha256 and meta["seed"] == 5 and meta["pe_jax_version"]
    assert meta["parameters"]["n_headings"] == 16 and meta["trajectories"] == idx
    f = gj["features"]
    assert [(x["properties"]["trajectory"], x["properties"]["player"]) for x in f] == [
        (idx[0], "evader"), (idx[0], "pursuer"), (idx[1], "evader"), (idx[1], "pursuer")]
    assert all(x["geometry"]["type"] == "LineString" for x in f)
    p = f[0]["properties"]
    assert p["escaped"] is True and p["escape_kind"] in ("type1", "type2") and p["escape_step"] == res["escape_step"][idx[0]]
    assert len(f[0]["geometry"]["coordinates"]) == len(p["steps"]) == p["escape_step"] + 1
    assert f[2]["properties"]["slack_before_escape"] is None  # NaN (no escape) is null
    tab = step_table(paths)
    for c in ("trajectory", "step", "t", "E_x", "P_y", "threat_vertex", "threat_direction", "margin", "s_empty"):
        assert c in tab and len(tab[c]) == len(tab["step"])
    rows = [int((tab["trajectory"] == i).sum()) for i in idx]
    steps = _steps(run["traces"])
    assert rows == [(steps <= res["escape_step"][idx[0]]).sum(), len(steps)]  # traced steps up to the escape, or all
    assert tab["step"][tab["trajectory"] == idx[0]].max() == res["escape_step"][idx[0]]
    np.testing.assert_allclose(tab["t"], tab["step"] * spec.dt)


def test_figures_command(run, tmp_path, capsys):
    """`figures DIR --trajectories K --geojson` (names carry the numbers, --force to overwrite) and
    the same picture from a run without traces (rerun); --trajectory i names its threat times."""
    from pe_jax_cli import main
    from sims.figures import figure_name

    d = tmp_path / "run"
    shutil.copytree(run["dir"], d)
    capsys.readouterr()
    assert main(["figures", str(d), "--trajectories", "3", "--geojson"]) == 0
    wrote = capsys.readouterr().out.strip().removeprefix("wrote ").split(", ")
    names = [p.rsplit("/", 1)[-1] for p in wrote]
    assert len(names) == 3 and names[0].startswith("trajectories-t") and names[0].endswith(".png")
    ids = [int(x) for x in names[0].removeprefix("trajectories-t").removesuffix(".png").split("-")]
    assert names == [figure_name("trajectories", ids), figure_name("trajectories", ids, ".geojson"),
                     figure_name("steps", ids, ".parquet")]
    assert not (d / "threat_times.png").exists()  # only what was asked for
    gj = json.loads((d / names[1]).read_text())
    summary = json.loads((d / "summary.json").read_text())
    assert gj["metadata"]["map_sha256"] == summary["map_sha256"] and gj["metadata"]["parameters"] == summary["parameters"]
    steps = pq.read_table(d / names[2])
    assert set(steps.column("trajectory").to_pylist()) == set(ids)
    assert json.loads(steps.schema.metadata[b"parameters"]) == summary["parameters"]
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    assert main(["figures", str(d), "--trajectories", "3", "--geojson"]) == 2
    assert "--force" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in d.iterdir()} == before
    assert main(["figures", str(d), "--indices", f"{ids[0]},{ids[-1]}", "--force"]) == 0
    assert (d / figure_name("trajectories", [ids[0], ids[-1]])).read_bytes()[:8] == PNG_MAGIC
    assert main(["figures", str(d), "--indices", f"{N}"]) == 2
    assert f"trajectories 0..{N - 1}" in capsys.readouterr().err
    assert main(["figures", str(d), "--trajectory", "2"]) == 0
    assert (d / "threat_times-t2.png").exists()
    # no traces: the chosen trajectories are rerun (all N here: one batch of the run's shape)
    bare = tmp_path / "bare"
    shutil.copytree(run["dir"], bare)
    (bare / "traces.parquet").unlink()
    assert main(["figures", str(bare), "--trajectories", str(N)]) == 0
    assert any(p.read_bytes()[:8] == PNG_MAGIC for p in bare.glob("trajectories-t*.png"))
    assert main(["figures", str(bare)]) == 2  # threat times need traces
    assert "--trace-stride" in capsys.readouterr().err
