"""The public Python API (sims.api, ``import sims as pe``): its runs are the command line's rows, its
results are easy to read, and what a user can get wrong is a PeJaxError.

Every kernel run here is spike, random_walk vs static, Vp/Ve = 1.5, N = 128, T = 60: the runs of
tests/test_cli_runs.py (through the command line) and tests/test_sweep.py's CHEAP pair (through a
sweep), so a run of the suite compiles each of the two kernel paths once for all three files.
"""

from __future__ import annotations

import json
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest

import sims as pe
from pe_jax_cli import main
from precompute.errors import MapError
from sims.sweep.tables import different_columns

N = 128
RUN = dict(vp=1.5, ve=1.0, n=N, steps=60, seed=3, pursuer="static")
CLI = ["--vp", "1.5", "--ve", "1", "-n", str(N), "--steps", "60", "--seed", "3", "--pursuer", "static"]


@pytest.fixture(scope="module")
def spike():
    return pe.build("spike")


@pytest.fixture(scope="module")
def result(spike):
    return pe.simulate(spike, **RUN)


def test_simulate_gives_the_rows_of_run(spike, result):
    from pe_jax.simulate import cached_tensors, run

    tensors, _ = cached_tensors(spike, 1.5, 1.0)
    assert not different_columns(run(spike, tensors, pe.RunSpec(**RUN)), result.columns)
    # a RunSpec and the map by name give the same run; settings override the spec's; tensors pass through
    again = pe.simulate("spike", pe.RunSpec(**{**RUN, "seed": 9}), seed=3, tensors=pe.map_tensors(spike, 1.5, 1.0))
    assert not different_columns(again.columns, result.columns)


def test_simulate_gives_the_rows_and_summary_of_the_cli(result, tmp_path):
    assert main(["simulate", "spike", *CLI, "-o", str(tmp_path)]) == 0
    table = pq.read_table(tmp_path / "trajectories.parquet").to_pydict()
    assert not different_columns({"trajectory": np.arange(N), **result}, table)
    written = json.loads((tmp_path / "summary.json").read_text())
    mine = json.loads(json.dumps(result.summary()))
    assert set(mine) == set(written)
    assert {k: v for k, v in mine.items() if k != "tensors"} == {k: v for k, v in written.items() if k != "tensors"}
    # the same tensors; a file read back from the cache also names its format version
    assert mine["tensors"].items() <= written["tensors"].items()


def test_a_fixed_start_as_an_array(spike):
    res = pe.simulate(spike, **RUN, start=np.array([[5.5, 3.0], [4.5, -0.5]]))
    assert res.spec.start == ((5.5, 3.0), (4.5, -0.5))
    assert set(res["E0_x"]) == {5.5} and set(res["P0_y"]) == {-0.5}
    assert json.loads(json.dumps(res.summary()))["parameters"]["start"] == [[5.5, 3.0], [4.5, -0.5]]


def test_result_reads_as_a_mapping_of_columns(result):
    from pe_jax.simulate import RESULT_COLUMNS

    assert list(result) == list(RESULT_COLUMNS) and result.n == N and result.traces is None
    assert all(np.asarray(result[c]).shape == (N,) for c in result)
    assert result["escaped"].dtype == bool
    assert f"{N} trajectories" in repr(result) and "Vp/Ve = 1.5" in repr(result)
    with pytest.raises(KeyError, match="no column 'nope'"):
        result["nope"]
    s = pe.summarise(result)
    assert s == result.summary()
    assert s["escaped"] == int(result["escaped"].sum()) and s["ci_low"] <= s["escape_prob"] <= s["ci_high"]
    assert s["map_sha256"] == result.geometry.spec.sha256 and s["seed"] == 3 and s["parameters"]["n"] == N
    stats_only = pe.summarise(result.columns, result.spec)
    assert stats_only.items() <= s.items()
    with pytest.raises(pe.PeJaxError, match="RunSpec"):
        pe.summarise(result.columns)


def test_to_pandas(result, monkeypatch):
    pd = pytest.importorskip("pandas")
    df = result.to_pandas()
    assert isinstance(df, pd.DataFrame) and len(df) == N and list(df.columns)[0] == "trajectory"
    assert df["escaped"].sum() == result["escaped"].sum()
    assert df.attrs["map_sha256"] == result.geometry.spec.sha256 and df.attrs["seed"] == 3


def test_to_pandas_without_pandas_names_the_extra(result, monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)  # as if pandas were not installed
    with pytest.raises(pe.PeJaxError, match=r"pip install 'pe-jax\[pandas\]'"):
        result.to_pandas()


def test_sweep_ratios_point_is_the_simulate_run(spike, result, tmp_path):
    sw = pe.sweep_ratios(spike, [1.5], tmp_path / "sw", n=N, steps=60, seed=3, pursuer="static", plots=False)
    (row,) = sw.rows
    assert row["escaped"] == int(result["escaped"].sum()) and row["ratio"] == 1.5
    curve = sw.curve()
    assert curve["ratio"].tolist() == [1.5] and curve["escape_prob"][0] == pytest.approx(row["escape_prob"])
    assert sw.pairs == [("random_walk", "static")]
    assert (tmp_path / "sw" / "summary.csv").exists() and (tmp_path / "sw" / "manifest.json").exists()
    table = pq.read_table(tmp_path / "sw" / "runs" / "ratio=1.5" / "random_walk-vs-static.parquet").to_pydict()
    assert not different_columns({"trajectory": np.arange(N), **result}, table)
    with pytest.raises(pe.PeJaxError, match="no pair adversary vs static"):
        sw.curve("adversary")
    pd = pytest.importorskip("pandas")
    df = sw.to_pandas()
    assert isinstance(df, pd.DataFrame) and len(df) == 1 and df.attrs["map_sha256"] == spike.spec.sha256


def test_load_map_and_build(tmp_path):
    spec = pe.load_map("l_shape")
    assert spec.name == "l_shape" and pe.load_map(spec) is spec
    geom = pe.build(spec)
    assert pe.build(geom) is geom and geom.num_regions == 3
    # a map file of one's own, with a repair: a warning, not a print
    f = tmp_path / "room.geojson"
    f.write_text(json.dumps({"type": "Feature", "properties": {"name": "room"}, "geometry": {
        "type": "Polygon", "coordinates": [[[0, 0], [2, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2], [0, 0]]]}}))
    with pytest.warns(UserWarning, match="room"):
        mine = pe.load_map(f)
    assert mine.name == "room" and mine.source == str(f)


@pytest.mark.parametrize("call, match", [
    (lambda: pe.load_map("no_such_map"), "unknown map 'no_such_map'"),
    (lambda: pe.build("missing/map.geojson"), "map file not found"),
    (lambda: pe.simulate("l_shape", vp=-1.0, ve=1.0), "positive"),
    (lambda: pe.simulate("l_shape", vp=1.0), "give the speeds ve"),
    (lambda: pe.simulate("l_shape", vp=1.0, ve=1.0, speed=3), "unknown run setting speed"),
    (lambda: pe.simulate("l_shape", vp=1.0, ve=1.0, start=((5.0, 5.0), (0.5, 0.5))), "outside the map"),
    (lambda: pe.simulate("l_shape", vp=1.0, ve=1.0, scenario="nope"), "unknown scenario 'nope'"),
    (lambda: pe.simulate("l_shape", vp=1.0, ve=1.0, start=(0.5, 0.5, 1.0)), r"start must be finite points"),
    (lambda: pe.simulate("l_shape", vp=1.0, ve=1.0, evader="waypoints", waypoints="0.5,0.5"), "waypoints must"),
    (lambda: pe.map_tensors(pe.build("l_shape"), 0.0, 1.0), "positive"),
    (lambda: pe.sweep_ratios("l_shape", "1:0.5:0.1", "unused"), "STOP 0.5 is below START 1"),
    (lambda: pe.sweep_ratios("l_shape", [1.0], "unused", colour="red"), "unknown sweep option colour"),
    (lambda: pe.sweep_ratios("l_shape", [1.0], "unused", evader="teleport"), "unknown evader 'teleport'"),
])
def test_bad_input_is_one_pe_jax_error(call, match, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing may be written; if it were, it lands here
    with pytest.raises(pe.PeJaxError, match=match):
        call()
    assert not any(tmp_path.iterdir())


def test_unknown_map_is_a_map_error():
    with pytest.raises(MapError):
        pe.simulate("no_such_map", vp=1.0, ve=1.0)


def test_tensors_of_other_speeds_are_refused(spike):
    stale = pe.map_tensors(spike, 1.5, 1.0)
    with pytest.raises(pe.PeJaxError, match="built with vp = 1.5, this run has 2.0"):
        pe.simulate(spike, vp=2.0, ve=1.0, n=4, steps=5, tensors=stale)
    with pytest.raises(pe.PeJaxError, match="unknown pursuer 'oracle'"):
        pe.simulate(spike, **{**RUN, "pursuer": "oracle"})


def test_importing_sims_imports_neither_jax_nor_matplotlib():
    import subprocess

    code = ("import sys, sims\nprint(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('jax', 'matplotlib', 'pandas')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
