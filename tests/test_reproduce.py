"""The named reproductions run and their numbers match the thesis (small sizes: --quick), and the
README's "Reproductions" claims hold as stated: Table 4.1 to 5·10⁻⁶ (5·10⁻⁴ at t_f), Prop. 4.2's
escape times and the S-set pursuer's least holding ratio in (1.70, 1.75]."""

import json
import math

import numpy as np
import pytest

from pe_jax_cli import main
from sims import reproduce as R


def test_table_4_1_matches_the_thesis(tmp_path, capsys):
    assert main(["reproduce", "table-4.1", "-o", str(tmp_path), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    rows = data["rows"]
    assert [r["t"] for r in rows] == [0.0, 0.5, 1.0, pytest.approx(math.sqrt(3))]
    # README: t_e, t_pe at t = 0, 0.5, 1 match the thesis to 5·10⁻⁶ (measured: at most 4.7·10⁻⁶, t_e at 0.5)
    for r in rows[:3]:
        assert set(r) >= {"t", "t_e", "t_pe", "thesis_t_e", "thesis_t_pe", "abs_err_t_e", "abs_err_t_pe"}
        assert abs(r["t_e"] - r["thesis_t_e"]) < 5e-6 and abs(r["t_pe"] - r["thesis_t_pe"]) < 5e-6
        assert r["abs_err_t_e"] == abs(r["t_e"] - r["thesis_t_e"]) and r["abs_err_t_pe"] < 5e-6
    # ... and 4·10⁻⁴ at t_f = √3, where the thesis prints 0.77525 and the geodesic gives 0.77565
    tf = rows[3]
    assert abs(tf["t_e"] - tf["thesis_t_e"]) < 5e-6 and abs(tf["t_pe"] - tf["thesis_t_pe"]) < 5e-4
    assert tf["thesis_t_pe"] == 0.77525 and round(tf["t_pe"], 5) == 0.77565
    # the escape window t_e < t_pe: from t = 0 (where t_e = t_pe = 2) to the crossing, found here by
    # bisection on the same geodesics: 1.27135 (README: "t ∈ (0, 1.26)"; the 400-sample curve: 1.2676)
    lo, hi = 1.0, 1.5
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        e, p = (x[0] for x in R.spike_times(np.array([mid]))[:2])
        lo, hi = (mid, hi) if e < p else (lo, mid)
    step = math.sqrt(3) / 399  # the curve's sample spacing
    window = data["escape_window"]
    assert 0 < window[0] <= step + 1e-12 and hi - step <= window[1] <= hi
    assert abs(hi - 1.27135) < 1e-5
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


# Prop. 4.2 (spike scenario, dt = 0.05, exact geodesics, one deterministic trajectory per run): each
# (evader, pursuer) pair compiles once (about 10 s on two idle cores), the steps cost little (400 steps
# of one trajectory: 0.2 s), so the default test runs the reproduction's own 400 steps for the two pairs
# the holding bracket needs, and the slow one runs the whole reproduction (4 pairs, 29 ratios).
PROP_4_2_DT, PROP_4_2_STEPS = 0.05, 400


@pytest.mark.slow  # 25 s; `pe-jax reproduce prop-4.2` runs the same
def test_prop_4_2_escape_and_holding_bracket():
    g = R._geom("spike")
    sc = g.spec.scenario("slower_evader")
    ratio0 = sc.vp / sc.ve
    assert ratio0 == pytest.approx(5 * math.sqrt(2) / 4)
    r, _ = R._scenario_run(g, ratio0, "adversary", "classic", PROP_4_2_STEPS, PROP_4_2_DT)
    assert r["escaped"] and r["escape_step"] == 46  # t = 2.3
    got = {}
    for ratio in (1.70, 1.75, ratio0, 2.0):
        r, _ = R._scenario_run(g, ratio, "adversary", "s_set", PROP_4_2_STEPS, PROP_4_2_DT)
        got[ratio] = (bool(r["escaped"]), int(r["escape_step"]), int(r["s_empty_steps"]))
    print(got)
    # loses at 1.70, holds from 1.75 on (the thesis' 5√2/4 and 2.0 included): the least holding ratio
    # of the 0.05 grid lies in (1.70, 1.75]
    assert got[1.70][0] and not got[1.75][0] and not got[ratio0][0] and not got[2.0][0]


@pytest.mark.slow
def test_prop_4_2_adversary_escapes_the_classic_pursuer(tmp_path):
    d = R.run("prop-4.2", tmp_path)
    assert d["dt"] == PROP_4_2_DT and d["steps"] == PROP_4_2_STEPS
    rows = {(r["evader"], r["pursuer"]): r for r in d["rows"]}
    print(rows, d["s_set_holds_from"], d["s_set_escapes_at"])
    # the adversary escapes the classic pursuer at t = 2.3, the shortest-escape evader at t = 2.4
    assert rows[("adversary", "classic")]["escaped"]
    assert rows[("adversary", "classic")]["escape_time"] == pytest.approx(2.3)
    assert rows[("shortest_escape", "classic")]["escaped"]
    assert rows[("shortest_escape", "classic")]["escape_time"] == pytest.approx(2.4)
    # the S-set pursuer holds against both at the thesis' Vp = 5√2/4
    assert d["ratio"] == pytest.approx(5 * math.sqrt(2) / 4)
    assert not rows[("adversary", "s_set")]["escaped"] and not rows[("shortest_escape", "s_set")]["escaped"]
    # against the adversary: holds from 1.75 on, loses at 1.70 (grid step 0.05 over [0.6, 2.0])
    ratios = [s["ratio"] for s in d["sweep"]]
    assert ratios[0] == 0.6 and ratios[-1] == 2.0 and len(ratios) == 29
    assert d["s_set_holds_from"] == pytest.approx(1.75) and d["s_set_escapes_at"] == pytest.approx(1.70)
    assert all(not s["escaped"] for s in d["sweep"] if s["ratio"] >= 1.75 - 1e-9)
    assert 1.70 < d["s_set_holds_from"] <= 1.75


@pytest.mark.slow
def test_table_6_1_runs(tmp_path):
    d = R.run("table-6.1", tmp_path, quick=True)
    assert [r["map"] for r in d["rows"]] == ["zigzag4", "office58_tree"]


@pytest.mark.slow
def test_fig_6_1_waypoint_evader_snapshots(tmp_path):
    d = R.run("fig-6.1", tmp_path, quick=True)
    assert not d["escaped"]  # the S-set pursuer keeps the waypoint evader in view at Vp = Ve
    assert (tmp_path / "snapshots.png").stat().st_size > 20_000 and (tmp_path / "threat-times.png").exists()
