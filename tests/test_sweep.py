"""`pe-jax sweep` (sims/sweep/, sims/stats.py, pe_jax_cli/sweep.py): ratio parsing, Kaplan–Meier, outputs, resuming, refusal, determinism.

Every kernel run here is spike, adversary vs s_set (one test adds random_walk vs static), N = 128, T = 60, so
the jitted batch compiles once per pair for the whole file; most tests copy one module-level sweep
instead of simulating again.
"""

import argparse
import csv
import json
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest

import pe_jax.simulate as S
from pe_jax_cli.sweep import add_parser
from precompute.errors import PeJaxError
from sims.stats import kaplan_meier, km_quantile
from sims.sweep import SUMMARY_COLUMNS, parse_ratios, run_sweep, table_path
from sims.sweep import executors as X
from sims.sweep.tables import different_columns

N, T = 128, 60
ADV = ("adversary", "s_set")
RW = ("random_walk", "s_set")
CHEAP = ("random_walk", "static")  # compiles in a third of the adversary's time: the pair added on resume


def _sweep(out, ratios=(1.0, 2.5), pairs=(ADV,), **kw):
    kw = {"n": N, "steps": T, "progress": False, "plots": False, **kw}
    n, steps = kw.pop("n"), kw.pop("steps")
    return run_sweep("spike", list(ratios), list(pairs), n, steps, out, **kw)


def _csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """One finished sweep: spike, Vp/Ve ∈ {1.0, 2.5}, adversary vs s_set."""
    out = tmp_path_factory.mktemp("sweep") / "base"
    rows = _sweep(out)
    return out, rows


@pytest.fixture
def counted(monkeypatch):
    """Counts the kernel runs of pe_jax.simulate.run (the sweep calls it through the module)."""
    calls = []
    real = S.run

    def run(geom, tensors, spec, **kw):
        calls.append((spec.vp / spec.ve, spec.evader, spec.pursuer))
        return real(geom, tensors, spec, **kw)

    monkeypatch.setattr(S, "run", run)
    return calls


# ----------------------------------------------------------------------------------------------
# pure functions


def test_parse_ratios_range_and_list():
    r = parse_ratios("1.0:2.0:0.05")
    assert len(r) == 21 and r[0] == 1.0 and r[-1] == 2.0 and r[3] == 1.15  # stop included, no float noise
    assert parse_ratios("1:2:0.3") == [1.0, 1.3, 1.6, 1.9]
    assert parse_ratios("1:1:0.5") == [1.0]
    assert parse_ratios("2.5, 1,1.5") == [1.0, 1.5, 2.5]


@pytest.mark.parametrize("text, why", [
    ("", "empty"), ("1:2", "three parts"), ("1:2:0", "STEP must be positive"), ("1:2:-0.1", "STEP must be positive"),
    ("2:1:0.5", "below START"), ("a,b", "not a number"), ("1,,2", "empty item"), ("0,1", "positive"),
    ("-1:2:0.5", "positive"), ("1,1.0", "twice"), ("nan", "finite"), ("1:inf:1", "finite"),
    ("1:1e9:1e-3", "is STEP right"), ("1:2:0.5,3", "mixes"),
])
def test_bad_ratios(text, why):
    with pytest.raises(PeJaxError, match=why) as e:
        parse_ratios(text)
    assert "--ratios" in str(e.value) and "START:STOP:STEP" in str(e.value)


def test_kaplan_meier_hand_case():
    # times 1 2 2+ 3 4+ 5 (+ censored). At risk / events: t=1 6/1, t=2 5/1 (the one censored at 2 is
    # still at risk), t=3 3/1, t=5 1/1 → S = 5/6, 5/6·4/5 = 2/3, 2/3·2/3 = 4/9, 0.
    t, s, at_risk = kaplan_meier([1, 2, 2, 3, 4, 5], [1, 1, 0, 1, 0, 1])
    assert t.tolist() == [0, 1, 2, 3, 5]
    np.testing.assert_allclose(s, [1, 5 / 6, 2 / 3, 4 / 9, 0])
    assert at_risk.tolist() == [6, 6, 5, 3, 1]
    assert km_quantile(t, s, 0.5) == 3.0 and km_quantile(t, s, 0.1) == 1.0
    # ties of events; everything censored at one horizon: S is 1 − the empirical CDF
    t, s, _ = kaplan_meier([0.5, 0.5, 1.0, 3.0, 3.0], [1, 1, 1, 0, 0])
    np.testing.assert_allclose(s, [1, 0.6, 0.4])
    assert km_quantile(t, s, 0.5) == 1.0 and km_quantile(t, s, 0.9) is None
    t, s, _ = kaplan_meier([3.0, 3.0], [0, 0])  # no events
    assert t.tolist() == [0.0] and s.tolist() == [1.0]


# ----------------------------------------------------------------------------------------------
# sweeps


def test_summary_columns_and_outputs(base):
    out, rows = base
    table = _csv(out / "summary.csv")
    assert tuple(table[0]) == SUMMARY_COLUMNS
    for c in ("ratio", "evader", "pursuer", "n", "escape_prob", "ci_low", "ci_high", "median_escape_time",
              "q10_escape_time", "q25_escape_time", "q75_escape_time", "q90_escape_time", "s_empty_rate", "seed",
              "steps", "dt"):
        assert c in SUMMARY_COLUMNS
    assert [(float(r["ratio"]), r["evader"], r["pursuer"]) for r in table] == [(1.0, *ADV), (2.5, *ADV)]
    for r, row in zip(table, rows):
        assert int(r["n"]) == N and int(r["steps"]) == T and float(r["dt"]) == 0.05 and int(r["seed"]) == 0
        assert float(r["ci_low"]) <= float(r["escape_prob"]) <= float(r["ci_high"])
        assert float(r["vp"]) == float(r["ratio"]) * float(r["ve"])
        assert row["escape_prob"] == float(r["escape_prob"])
        runs = pq.read_table(out / table_path(float(r["ratio"]), *ADV)).to_pydict()
        assert len(runs["escaped"]) == N and sum(runs["escaped"]) == int(r["escaped"])
    m = json.loads((out / "manifest.json").read_text())
    for k in ("map", "map_sha256", "n", "steps", "dt", "seed", "ve", "geodesic", "starts", "scenario", "n_headings",
              "evader_headings", "pe_jax_version", "jax_version"):
        assert k in m["params"]
    assert m["ratios"] == ["1.0", "2.5"] and m["pairs"] == [list(ADV)]
    assert all(p["wall_s"] > 0 for p in m["points"].values()) and len(m["points"]) == 2
    assert m["critical_ratio"]["ratio"] == pytest.approx(1.0, abs=2e-3)


def test_resume_skips_finished_points_and_adds_ratios_and_pairs(base, tmp_path, counted):
    out = tmp_path / "s"
    shutil.copytree(base[0], out)
    old = {r: (out / table_path(r, *ADV)).stat().st_mtime_ns for r in (1.0, 2.5)}
    rows = _sweep(out)  # same request: nothing runs, the rows come back bit for bit
    assert counted == [] and rows == base[1]
    rows = _sweep(out, ratios=(1.0, 1.5, 2.5))  # one ratio more: only it runs
    assert counted == [(1.5, *ADV)]
    assert [rows[0], rows[2]] == base[1]
    assert {r: (out / table_path(r, *ADV)).stat().st_mtime_ns for r in (1.0, 2.5)} == old
    counted.clear()
    rows = _sweep(out, ratios=(1.0, 1.5, 2.5), pairs=(ADV, CHEAP))  # one pair more: only its points run
    assert sorted(counted) == [(1.0, *CHEAP), (1.5, *CHEAP), (2.5, *CHEAP)]
    expect = [(x, e) for x in (1.0, 1.5, 2.5) for e in ("adversary", "random_walk")]
    assert [(r["ratio"], r["evader"]) for r in rows] == expect
    assert len(_csv(out / "summary.csv")) == 6
    counted.clear()
    rows = _sweep(out, ratios=(2.5,))  # a subset: summary shows the request, the manifest keeps everything
    assert counted == [] and rows == [base[1][1]] and len(_csv(out / "summary.csv")) == 1
    assert len(json.loads((out / "manifest.json").read_text())["points"]) == 6


def test_same_seed_gives_identical_summary(base, tmp_path):
    out = tmp_path / "again"
    _sweep(out)
    assert (out / "summary.csv").read_text() == (base[0] / "summary.csv").read_text()
    for r in (1.0, 2.5):
        assert not different_columns(pq.read_table(out / table_path(r, *ADV)), pq.read_table(base[0] / table_path(r, *ADV)))


def test_changed_parameter_refused_without_force(base, tmp_path, counted):
    out = tmp_path / "s"
    shutil.copytree(base[0], out)
    before = (out / "manifest.json").read_text()
    for kw, name in (({"seed": 1}, "seed"), ({"n": 64}, "n"), ({"dt": 0.1}, "dt"), ({"ve": 2.0}, "ve"),
                     ({"geodesic": "exact"}, "geodesic"), ({"starts": "eq31"}, "starts")):
        with pytest.raises(PeJaxError, match=f"{name}: .*--force"):
            _sweep(out, **kw)
    assert counted == [] and (out / "manifest.json").read_text() == before
    rows = _sweep(out, seed=1, ratios=(1.0,), force=True)  # --force: start over with the new parameters
    assert counted == [(1.0, *ADV)] and rows[0]["seed"] == 1
    m = json.loads((out / "manifest.json").read_text())
    assert m["params"]["seed"] == 1 and list(m["points"]) == ["1.0|adversary|s_set"]
    assert not (out / table_path(2.5, *ADV)).exists()
    # a directory with sweep outputs but no manifest is not overwritten either
    (out / "manifest.json").unlink()
    with pytest.raises(PeJaxError, match="no manifest"):
        _sweep(out, seed=1, ratios=(1.0,))


def test_other_code_refused_without_force(base, tmp_path, counted, monkeypatch):
    """Code with the same version string can give other numbers: a sweep resumed by other sources
    (their fingerprint) refuses to reuse its finished points, as for any other parameter."""
    out = tmp_path / "s"
    shutil.copytree(base[0], out)
    before = (out / "manifest.json").read_text()
    assert json.loads(before)["params"]["source"] == X.source_fingerprint()
    monkeypatch.setattr(X, "source_fingerprint", lambda: "0123456789abcdef")
    with pytest.raises(PeJaxError, match="source: .* → '0123456789abcdef'.*--force"):
        _sweep(out)
    assert counted == [] and (out / "manifest.json").read_text() == before


def test_escape_probability_non_increasing_in_ratio(base, tmp_path):
    out = tmp_path / "s"
    shutil.copytree(base[0], out)
    rows = _sweep(out, ratios=(1.0, 1.5, 2.5))
    _check_non_increasing(rows)
    assert rows[0]["escaped"] > 0  # the test has teeth: escapes happen at the lowest ratio


def _check_non_increasing(rows):
    by_pair = {}
    for r in rows:
        by_pair.setdefault((r["evader"], r["pursuer"]), []).append(r)
    for pts in by_pair.values():
        pts.sort(key=lambda r: r["ratio"])
        for i, a in enumerate(pts):
            for b in pts[i + 1:]:
                assert b["escape_prob"] <= a["ci_high"], (a, b)


@pytest.mark.slow
def test_escape_probability_non_increasing_in_ratio_big(tmp_path):
    rows = _sweep(tmp_path / "big", ratios=np.arange(1.0, 3.01, 0.25), pairs=(ADV, RW), n=1024, steps=200)
    _check_non_increasing(rows)


def _cli(argv):
    ap = argparse.ArgumentParser(prog="pe-jax")
    add_parser(ap.add_subparsers(dest="command", required=True))
    args = ap.parse_args(argv)
    return args.func(args)


def test_cli_plots_and_bad_input(base, tmp_path, capsys):
    out = tmp_path / "s"
    shutil.copytree(base[0], out)
    argv = ["sweep", "spike", "--ratios", "1.0,2.5", "--evader", "adversary", "--pursuer", "s_set", "-n", str(N),
            "--steps", str(T), "-o", str(out)]
    assert _cli(argv) == 0  # every point reused: only the summary and the plots are written
    text = capsys.readouterr().out
    assert "0 computed, 2 reused" in text and "adversary" in text
    for name in ("escape_probability.png", "escape_time.png", "survival.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(PeJaxError, match="--ratios '1:2': a range has three parts"):
        _cli(argv[:3] + ["1:2"] + argv[4:])
    with pytest.raises(PeJaxError, match="unknown scenario"):
        _cli(argv[:2] + ["--scenario", "nope"] + argv[2:-1] + [str(tmp_path / "x")])
    with pytest.raises(PeJaxError, match="give one of them"):  # a scenario's starts are its positions
        _cli(argv[:2] + ["--scenario", "slower_evader", "--starts", "eq31"] + argv[2:-1] + [str(tmp_path / "x")])
    assert not (tmp_path / "x").exists()


def test_scenario_starts(tmp_path):
    rows = _sweep(tmp_path / "sc", ratios=(1.25,), scenario="slower_evader")
    m = json.loads((tmp_path / "sc" / "manifest.json").read_text())
    assert m["params"]["scenario"] == "slower_evader" and m["params"]["starts"] is None
    assert rows[0]["ve"] == 1.0 and rows[0]["vp"] == 1.25


def test_interrupted_sweep_resumes_where_it_stopped(tmp_path, monkeypatch, counted):
    """A sweep whose second point raises keeps its first point (table and manifest entry); run again,
    it reuses that point, computes the rest, and writes the summary.csv of an uninterrupted sweep, byte
    for byte. Spike, random_walk vs static (CHEAP, N, T: the compile the resume test above makes)."""
    from sims.sweep import sweep_differences

    ratios, pairs = (1.0, 1.5, 2.5), (CHEAP,)
    first_key = "1.0|random_walk|static"
    out = tmp_path / "interrupted"
    real = S.run  # the counting wrapper
    attempts = []

    def fail_second(geom, tensors, spec, **kw):
        attempts.append(spec.vp / spec.ve)
        if len(attempts) == 2:
            raise RuntimeError("injected failure in the second point")
        return real(geom, tensors, spec, **kw)

    with monkeypatch.context() as mp:
        mp.setattr(S, "run", fail_second)
        with pytest.raises(RuntimeError, match="injected failure"):
            _sweep(out, ratios=ratios, pairs=pairs)
    assert attempts == [1.0, 1.5] and counted == [(1.0, *CHEAP)]
    m = json.loads((out / "manifest.json").read_text())
    assert list(m["points"]) == [first_key]  # the finished point is recorded, the failed one is not
    assert (out / table_path(1.0, *CHEAP)).exists() and not (out / table_path(1.5, *CHEAP)).exists()
    assert not (out / "summary.csv").exists()
    first = m["points"][first_key]
    first_mtime = (out / table_path(1.0, *CHEAP)).stat().st_mtime_ns

    counted.clear()
    rows = _sweep(out, ratios=ratios, pairs=pairs)  # no failure this time
    assert counted == [(1.5, *CHEAP), (2.5, *CHEAP)]  # the first point is not simulated again
    m = json.loads((out / "manifest.json").read_text())
    last = m["invocations"][-1]
    assert (last["computed"], last["skipped"]) == (2, 1)
    assert m["points"][first_key] == first  # reused as it was (row, wall time, finish time)
    assert (out / table_path(1.0, *CHEAP)).stat().st_mtime_ns == first_mtime
    assert sorted(m["points"]) == sorted(f"{r}|random_walk|static" for r in ("1.0", "1.5", "2.5"))

    counted.clear()
    whole = tmp_path / "whole"
    rows_whole = _sweep(whole, ratios=ratios, pairs=pairs)
    assert len(counted) == 3
    last = json.loads((whole / "manifest.json").read_text())["invocations"][-1]
    assert (last["computed"], last["skipped"]) == (3, 0)
    assert (out / "summary.csv").read_bytes() == (whole / "summary.csv").read_bytes()
    assert len(_csv(out / "summary.csv")) == 3
    assert rows == rows_whole
    assert sweep_differences(out, whole) == []  # every table too


# ----------------------------------------------------------------------------------------------
# provenance (issue 13: "Metadata travels with every table") and the plots


def test_rows_and_tables_carry_the_provenance(base):
    import pe_jax
    from sims.maps import resolve_map

    out, rows = base
    want = {"map": "spike", "map_sha256": resolve_map("spike").sha256, "pe_jax_version": pe_jax.__version__,
            "starts": "random", "geodesic": "field"}
    for r, row in zip(_csv(out / "summary.csv"), rows):
        assert {k: r[k] for k in want} == want and {k: row[k] for k in want} == want
    for ratio in (1.0, 2.5):
        meta = {k.decode(): v.decode() for k, v in pq.read_schema(out / table_path(ratio, *ADV)).metadata.items()}
        assert {k: meta[k] for k in want} == want and float(meta["ratio"]) == ratio
        params = json.loads(meta["parameters"])
        assert (params["vp"], params["evader"], params["pursuer"], params["n"]) == (ratio, *ADV, N)


def test_manifest_of_before_the_provenance_resumes(base, tmp_path, counted):
    """A manifest written before rows carried their provenance (and before the guard parameter,
    LATER_KEYS) resumes: nothing runs, and summary.csv gets the provenance from the sweep's parameters."""
    from sims.stats import PROVENANCE_KEYS

    out = tmp_path / "old"
    shutil.copytree(base[0], out)
    m = json.loads((out / "manifest.json").read_text())
    del m["params"]["guard"]
    for pt in m["points"].values():
        for k in PROVENANCE_KEYS[1:]:
            del pt["row"][k]
    (out / "manifest.json").write_text(json.dumps(m))
    (out / "summary.csv").unlink()
    rows = _sweep(out)
    assert counted == [] and rows == base[1]
    assert (out / "summary.csv").read_bytes() == (base[0] / "summary.csv").read_bytes()


def test_survival_plot_draws_every_ratio_or_names_those_it_leaves_out(tmp_path):
    from sims.sweep.plots import SURVIVAL_CURVES, _left_out, plot_escape_time, plot_survival, survival_ratios

    five = parse_ratios("1.0:1.8:0.2")
    assert survival_ratios(five) == five  # the five of the issue, 1.2 included
    many = parse_ratios("1.0:2.0:0.1")
    shown = survival_ratios(many)
    assert len(shown) == SURVIVAL_CURVES and shown[0] == 1.0 and shown[-1] == 2.0
    text = _left_out(many, shown)
    assert text.startswith(f"\n{SURVIVAL_CURVES} of 11 ratios drawn; left out: Vp/Ve = ")
    assert all(f"{r:g}" in text for r in many if r not in shown) and _left_out(five, five) == ""
    rng = np.random.default_rng(0)
    curves = {ADV: [(r, rng.uniform(0, 3, 50), rng.uniform(size=50) < 0.5) for r in shown]}
    plot_survival(curves, tmp_path / "s.png", map_name="spike", n=50, horizon=3.0, all_ratios=many)
    rows = [{"map": "spike", "ratio": r, "evader": "adversary", "pursuer": "s_set", "n": 50, "steps": 60, "dt": 0.05,
             "horizon": 3.0, "escaped": k, "median_escape_time": None if k == 0 else 1.0 / r,
             "q25_escape_time": None if k == 0 else 0.5 / r, "q75_escape_time": None if k == 0 else 1.5 / r}
            for r, k in zip(five, (40, 20, 5, 1, 0))]
    plot_escape_time(rows, tmp_path / "t.png")
    plot_escape_time([dict(r, escaped=0, median_escape_time=None) for r in rows], tmp_path / "none.png")
    for name in ("s.png", "t.png", "none.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
