"""The named reproductions run and their numbers match the thesis (small sizes: --quick)."""

import json

import pytest

from pe_jax_cli import main
from sims import reproduce as R


def test_table_4_1_matches_the_thesis(tmp_path, capsys):
    assert main(["reproduce", "table-4.1", "-o", str(tmp_path), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert [r["t"] for r in rows][:3] == [0.0, 0.5, 1.0]
    for r in rows[:3]:  # the thesis prints 5-6 digits: within 1e-4 at t = 0, 0.5, 1.0
        assert set(r) >= {"t", "t_e", "t_pe", "thesis_t_e", "thesis_t_pe"}
        assert abs(r["t_e"] - r["thesis_t_e"]) < 1e-4 and abs(r["t_pe"] - r["thesis_t_pe"]) < 1e-4
    assert (tmp_path / "report.md").exists() and (tmp_path / "fig-4.3.png").stat().st_size > 10_000
    # nothing is overwritten without --force
    assert main(["reproduce", "table-4.1", "-o", str(tmp_path)]) == 2


def test_omega_reproductions(tmp_path):
    d = R.run("fig-5.4", tmp_path / "a", quick=True)
    assert d["paths"] == 14 and d["empty_all"] == []
    assert all(d["kept_fixed_point"][s] <= d["kept_all"][s] + 1e-12 for s in d["kept_all"])
    d = R.run("fig-6.5", tmp_path / "b", quick=True)
    by_ratio = {r["ratio"]: r for r in d["rows"]}
    assert by_ratio[0.8]["empty"] and not by_ratio[1.2]["empty"]
    assert by_ratio[1.2]["iterations"] == 2  # the thesis: converged in 2 iterations
    for name in ("a", "b"):
        assert (tmp_path / name / "report.md").exists()


def test_unknown_reproduction_is_a_clear_error(capsys):
    assert main(["reproduce", "table-9.9"]) == 2
    assert "unknown reproduction" in capsys.readouterr().err


@pytest.mark.slow
def test_prop_4_2_adversary_escapes_the_classic_pursuer(tmp_path):
    d = R.run("prop-4.2", tmp_path, quick=True)
    rows = {(r["evader"], r["pursuer"]): r for r in d["rows"]}
    assert rows[("adversary", "classic")]["escaped"]
    assert d["s_set_holds_from"] is not None


@pytest.mark.slow
def test_table_6_1_runs(tmp_path):
    d = R.run("table-6.1", tmp_path, quick=True)
    assert [r["map"] for r in d["rows"]] == ["zigzag4", "office58_tree"]


@pytest.mark.slow
def test_fig_6_1_waypoint_evader_snapshots(tmp_path):
    d = R.run("fig-6.1", tmp_path, quick=True)
    assert not d["escaped"]  # the S-set pursuer keeps the waypoint evader in view at Vp = Ve
    assert (tmp_path / "snapshots.png").stat().st_size > 20_000 and (tmp_path / "threat-times.png").exists()
