"""`pe-jax verify` (sims/verify.py, pe_jax_cli/verify.py): the counterexample classification on
synthetic results, the ground-truth checks, the verdict, the outputs' fields, refusal without
--force, and the single-trajectory reruns equal to the run's rows.

The fast tests run the kernel on l_shape only, with one evader, one ratio and no refinement rerun
(one compile); the refinement, the pictures and the reproduce target over every map are ``slow``."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from pe_jax_cli import main
from sims import reproduce as R
from sims import verify as V

NAN = float("nan")


def synthetic(**cols) -> dict:
    """A results dict of six trajectories (the columns of pe_jax.simulate.run that verify reads)."""
    base = {
        "escaped": [True, True, True, True, False, True],
        "in_s_before_escape": [True, True, False, True, False, True],
        "slack_before_escape": [0.5, 0.0, 0.7, -1e-6, NAN, NAN],
        "escape_kind": ["type1", "type2", "type1", "type2", "", "type1"],
        "first_s_empty_cause": ["region", "region", "threat", "guard", "threat", "region"],
        "escape_region": [3, 1, 0, 2, -1, -1],
        "escape_step": [10, 20, 30, 40, -1, 50],
        "start_guarded": [True] * 6,
        "E_x": [0.0] * 6, "E_y": [0.0] * 6, "P_x": [0.0] * 6, "P_y": [0.0] * 6,
    }
    base.update(cols)
    return {k: np.asarray(v) for k, v in base.items()}


def test_counterexample_exactly_when_in_s_before_and_slack_nonnegative():
    r = synthetic()
    ce = V.counterexample_mask(r)
    want = r["escaped"] & r["in_s_before_escape"] & (np.nan_to_num(r["slack_before_escape"], nan=-1.0) >= 0)
    assert ce.tolist() == want.tolist() == [True, True, False, False, False, False]
    # slack exactly 0 counts, a tiny negative slack does not, NaN (no slack recorded) does not
    assert V.counterexample_mask(synthetic(slack_before_escape=[0.0] * 6))[:4].tolist() == [True, True, False, True]
    assert not V.counterexample_mask(synthetic(escaped=[False] * 6)).any()
    t = V.tally(r)
    assert t["n"] == 6 and t["escaped"]["count"] == 5 and t["counterexamples"]["count"] == 2
    assert t["by_kind"]["type1"]["count"] == 3 and t["by_kind"]["type2"]["count"] == 2
    assert t["by_cause"]["region"]["count"] == 3 and t["by_cause"]["threat"]["count"] == 1
    assert t["by_cause"]["guard"]["count"] == 1 and t["s_empty_by_cause"]["threat"] == 2
    assert t["in_s_before_escape"] == 4 and t["counterexamples_real"] == 2
    lo, hi = t["counterexamples"]["ci_low"], t["counterexamples"]["ci_high"]
    assert 0 < lo < 2 / 6 < hi < 1


def test_escape_rows_and_ground_truth(geometry):
    geom = geometry("l_shape")
    W = geom.spec.polygon
    x1, y1 = W.bounds[2:]
    inside = np.asarray(W.representative_point().coords[0])
    outside = np.array([x1 + 1.0, y1 + 1.0])
    r = synthetic(E_x=[inside[0], outside[0]] + [inside[0]] * 4, E_y=[inside[1], outside[1]] + [inside[1]] * 4,
                  P_x=[inside[0]] * 6, P_y=[inside[1]] * 6)
    checks = V.escape_checks(geom, r)
    assert checks["evader_outside_w"].tolist() == [False, True, False, False, False, False]
    # E = P: surveillance holds in exact geometry, so these kernel escapes would be artefacts
    assert checks["exact_surveillance"].tolist() == [True, False, True, True, False, True]
    spec = V.VerifyPlan(n=6, steps=60).spec(1.5, "random_walk")
    assert (spec.pursuer, spec.guard, spec.starts, spec.vp, spec.ve) == ("s_set", "eq31", "guarded", 1.5, 1.0)
    rows = V.escape_rows("l_shape", 1.5, "random_walk", spec, r, checks)
    assert [row["index"] for row in rows] == [0, 1, 2, 3, 5]
    assert set(V.ESCAPE_CSV_COLUMNS) <= set(rows[0])
    for row in rows:
        i = row["index"]
        assert row["counterexample"] == bool(r["in_s_before_escape"][i] and r["slack_before_escape"][i] >= 0)
        assert row["escape_time"] == pytest.approx(r["escape_step"][i] * spec.dt)
    assert V.diagnose(rows[1], 0.1).startswith("evader outside W")
    assert V.diagnose({**rows[0], "exact_surveillance": False, "slack_before": 0.05}, 0.1).startswith("slack below")
    assert V.diagnose({**rows[0], "exact_surveillance": False, "slack_before": 0.5}, 0.1) == ""


def _point(rows, refinement=None, whole=None, ratio=1.5):
    spec = V.VerifyPlan().spec(ratio, "adversary")
    r = {"escaped": np.array([True]), "in_s_before_escape": np.array([True]), "slack_before_escape": np.array([0.1]),
         "escape_kind": np.array(["type1"]), "first_s_empty_cause": np.array(["region"]),
         "start_guarded": np.array([True])}
    return V.PointResult(ratio, "adversary", spec, V.tally(r), rows, refinement or {}, whole or {})


def _ce(index, outside=False):
    return {"index": index, "counterexample": True, "evader_outside_w": outside, "exact_surveillance": False}


def _outcome(escaped, ce):
    return {"escaped": escaped, "counterexample": ce, "real_counterexample": ce, "evader_outside_w": False}


def _whole(ce_fine):
    def t(k):
        return {"n": 10, "escaped": {"count": k}, "counterexamples": {"count": k}, "counterexamples_real": k}

    return {"dt": t(1), "dt/2": t(1), "dt/4": t(ce_fine)}


def test_verdict():
    plan = V.VerifyPlan(exact=False)
    assert V.verdict([_point([])], plan)["kind"] == "none"
    assert V.verdict([_point([_ce(3, outside=True)])], plan)["kind"] == "artefact"
    gone = {3: {"dt/2": _outcome(True, True), "dt/4": _outcome(False, False)}}
    v = V.verdict([_point([_ce(3)], gone, _whole(0))], plan)
    assert v["kind"] == "discretisation" and v["per_trajectory"]["dt/4"] == {"rerun": 1, "still_escape": 0,
                                                                             "still_counterexample": 0}
    assert V.verdict([_point([_ce(3)], gone, _whole(2))], plan)["kind"] == "gap"  # the whole runs still have some
    stays = {3: {"dt/2": _outcome(True, True), "dt/4": _outcome(True, True)}}
    assert V.verdict([_point([_ce(3)], stays, _whole(0))], plan)["kind"] == "gap"


def test_refined_spec_keeps_the_horizon():
    spec = V.VerifyPlan(steps=100, dt=0.05).spec(2.0, "random_walk")
    fine = V.refined(spec, 4)
    assert fine.steps * fine.dt == pytest.approx(spec.steps * spec.dt) and fine.steps == 400
    assert fine.turn_sigma == pytest.approx(spec.turn_sigma / 2)
    names = V.variants(spec, V.VerifyPlan())
    assert list(names) == ["dt/2", "dt/4", "K=16", "K=32", "K=64"]
    assert names["K=64"].n_headings == 64 and names["K=64"].dt == spec.dt


# ----------------------------------------------------------------------------------------------
# the command, end to end on l_shape (one kernel configuration, compiled once for the module)

ARGS = ["l_shape", "--ratios", "1.5", "--evader", "random_walk", "-n", "24", "--steps", "30", "--refine-n", "0",
        "--refine-headings", "32", "--no-exact"]


@pytest.fixture(scope="module")
def verified(tmp_path_factory):
    out = tmp_path_factory.mktemp("verify") / "l_shape"
    assert main(["verify", *ARGS, "-o", str(out)]) == 0
    return out


def test_verify_outputs(verified):
    out = verified
    data = json.loads((out / "verify.json").read_text())
    assert data["map"] == "l_shape" and len(data["map_sha256"]) == 64 and data["pe_jax_version"]
    assert data["ratios"] == [1.5] and data["seed"] == 0 and data["guard"] == "eq31" and data["starts"] == "guarded"
    (p,) = data["points"]
    assert p["evader"] == "random_walk" and p["parameters"]["pursuer"] == "s_set"
    assert p["parameters"]["n"] == 24 and p["parameters"]["steps"] == 30 and p["parameters"]["guard"] == "eq31"
    t = p["tally"]
    assert t["n"] == 24 and t["start_guarded"] == 24  # guarded starts
    assert set(t["by_kind"]) == {"type1", "type2"} and set(t["by_cause"]) >= {"region", "threat", "guard"}
    for share in (t["escaped"], t["counterexamples"], *t["by_kind"].values()):
        assert 0 <= share["ci_low"] <= share["ci_high"] <= 1
    assert sum(t["by_kind"][k]["count"] for k in ("type1", "type2")) == t["escaped"]["count"]
    assert data["verdict"]["kind"] in ("none", "artefact", "discretisation", "gap")
    with (out / "escapes.csv").open() as f:
        reader = csv.DictReader(f)
        assert set(V.ESCAPE_CSV_COLUMNS) <= set(reader.fieldnames)
        rows = list(reader)
    assert len(rows) == t["escaped"]["count"]
    for row in rows:
        assert row["counterexample"] == str(row["in_s_before"] == "True" and float(row["slack_before"]) >= 0)
    report = (out / "report.md").read_text()
    for heading in ("## Verdict", "## Escapes", "## Counterexamples", "## Refinement of single trajectories",
                    "## Whole runs at smaller steps"):
        assert heading in report
    assert data["map_sha256"] in report and "| 1.5 | random_walk | 24 |" in report


def test_verify_refuses_without_force(verified, capsys):
    capsys.readouterr()
    assert main(["verify", *ARGS, "-o", str(verified)]) == 2
    assert "--force" in capsys.readouterr().err
    stale = verified / V.picture_name(9.0, "adversary", 1)
    stale.write_bytes(b"old")
    assert main(["verify", *ARGS, "-o", str(verified), "--force"]) == 0  # compiled already: quick
    assert not stale.exists()  # --force leaves no picture of an earlier run beside the new report


def test_resume_reuses_finished_points(tmp_path, monkeypatch, verified):
    """A run interrupted after its points were computed goes on from its checkpoints: nothing reruns."""
    plan = V.VerifyPlan(ratios=(1.5,), evaders=("random_walk",), n=24, steps=30, refine_n=0, headings=(32,),
                        exact=False)

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(V, "write_outputs", interrupted)
    with pytest.raises(KeyboardInterrupt):
        V.verify_map("l_shape", tmp_path, plan)
    assert list((tmp_path / V.CHECKPOINTS).glob("point-*.json"))
    monkeypatch.undo()
    with pytest.raises(Exception, match="--resume"):
        V.verify_map("l_shape", tmp_path, plan)  # the checkpoints count as outputs

    class Seen(V.Reporter):
        runs: list = []
        notes: list = []

        def run(self, text, total):
            self.runs.append(text)

        def note(self, text):
            self.notes.append(text)

    seen = Seen()
    data = V.verify_map("l_shape", tmp_path, plan, resume=True, reporter=seen)
    assert seen.runs == [] and any("checkpoint" in n for n in seen.notes)
    assert data["resumed_points"] == 1 and data["points"][0]["tally"]["n"] == 24
    assert not (tmp_path / V.CHECKPOINTS).exists() and (tmp_path / "report.md").exists()


def test_rerun_equals_the_runs_rows(verified, geometry):
    """rerun (the refinement's batched reruns) gives the run's own rows for the same spec and starts."""
    from pe_jax.simulate import cached_tensors, run

    geom = geometry("l_shape")
    tensors, _ = cached_tensors(geom, 1.5, 1.0)
    spec = V.VerifyPlan(n=24, steps=30, evaders=("random_walk",)).spec(1.5, "random_walk")
    whole = run(geom, tensors, spec, chunk=24, pad_to=24)  # the shape verify compiled
    idx = np.array([3, 7, 20])
    starts = V.starts_of(geom, tensors, spec, idx)
    assert np.allclose(starts[0], np.stack([whole["E0_x"][idx], whole["E0_y"][idx]], -1))
    again = V.rerun(geom, tensors, spec, idx, starts, batch=24)
    for c, v in whole.items():
        np.testing.assert_array_equal(again[c], v[idx], err_msg=c)


def test_exact_last_steps_judge_the_kernels_states(geometry):
    """exact_last_steps on escapes of the static pursuer (l_shape, random starts): the point moved to
    is P itself (candidate 0), the kernel's candidates at the escape step are the reference's within
    the back-off, and exact geometry's S set at the escape step agrees with the kernel's there."""
    from pe_jax.simulate import cached_tensors, run
    from pe_jax.spec import RunSpec
    from precompute.tolerances import wall_backoff

    geom = geometry("l_shape")
    tensors, _ = cached_tensors(geom, 1.5, 1.0)
    spec = RunSpec(vp=1.5, ve=1.0, steps=100, n=64, pursuer="static", evader="random_walk")
    res = run(geom, tensors, spec)
    (escaped,) = np.nonzero(np.asarray(res["escaped"]) & (np.asarray(res["escape_step"]) >= 2))
    assert len(escaped) >= 3
    for i in escaped[:3]:
        ex = V.exact_last_steps(geom, tensors, spec, int(i))
        assert ex["step"] == res["escape_step"][i]
        assert ex["moved_to_differs_by"] <= ex["tol"]
        assert ex["candidates_differ_by"] <= wall_backoff(geom.spec.tol.scale, x64=False) + 4 * ex["tol"]
        traces: dict = {}
        run(geom, tensors, spec.replace(trace_stride=1), lo=int(i), hi=int(i) + 1, traces=traces)
        assert ex["s_empty_at_escape"] == bool(traces["s_empty"][0][ex["step"]])  # the kernel's S set there


def test_diagnosis_from_the_exact_last_steps():
    row = {"evader_outside_w": False, "exact_surveillance": False, "region": 2, "slack_before": 0.05}
    steps = {"tol": 1e-3, "candidates_differ_by": 0.0, "score_before": 0.02, "s_empty_at_escape": True,
             "best_score_at_escape": -0.01}
    assert "a counterexample of the discrete step" in V.diagnose({**row, "exact_steps": steps}, 0.2)
    lost = {**steps, "s_empty_at_escape": False, "best_score_at_escape": 0.03, "candidates_differ_by": 0.05}
    text = V.diagnose({**row, "exact_steps": lost}, 0.2)
    assert "not empty at the escape step" in text and "candidates differ" in text
    assert V.diagnose({**row, "exact_steps": {**steps, "score_before": -0.01}}, 0.2).startswith("not in S")
    assert V.diagnose(row, 0.2).startswith("slack below the field's error bound")


def test_exact_reruns_pad_to_a_power_of_two():
    assert [V.exact_batch(m) for m in (0, 1, 2, 3, 5, 64, 100)] == [1, 1, 2, 4, 8, V.RERUN_BATCH, V.RERUN_BATCH]


def test_reproduce_target_registered(tmp_path, monkeypatch, verified):
    """The reproduce target, on l_shape only with the module's plan (compiled already)."""
    assert "verify" in R.REPRODUCTIONS
    monkeypatch.setattr(R, "VERIFY_MAPS", ("l_shape",))
    monkeypatch.setattr(R, "VERIFY_QUICK", {"ratios": (1.5,), "evaders": ("random_walk",), "n": 24, "steps": 30,
                                            "refine_n": 0, "headings": (32,), "exact": False})
    data = R.run("verify", tmp_path, quick=True)
    (row,) = data["maps"]
    assert row["map"] == "l_shape" and row["n"] == 24 and row["verdict"] in ("none", "artefact", "discretisation", "gap")
    assert (tmp_path / "report.md").exists() and (tmp_path / "l_shape" / "verify.json").exists()


# ----------------------------------------------------------------------------------------------
# slow: refinement, pictures, every map


@pytest.mark.slow
def test_refinement_and_pictures_on_spike(tmp_path):
    """The adversary on spike at Vp/Ve = 1.5 (seed 0): trajectory 167 escaped as a counterexample when
    this was written (the float32 kernel let the evader through the spike's corner at a = (−1, 4));
    whatever the kernel does now, every counterexample is rerun, diagnosed and drawn."""
    data = V.verify_map("spike", tmp_path, V.VerifyPlan(ratios=(1.5,), evaders=("adversary",), n=200, refine_n=64,
                                                        sample=3), force=True)
    (p,) = data["points"]
    for c in p["counterexamples"]:
        assert set(c["refinement"]) == {"run", "dt/2", "dt/4", "K=16", "K=32", "K=64", "exact"}
        assert c["refinement"]["K=32"] == c["refinement"]["run"]
        assert c["picture"] and (tmp_path / c["picture"]).stat().st_size > 20_000
        if c["evader_outside_w"]:
            assert c["diagnosis"].startswith("evader outside W")
    if p["counterexamples"] and all(c["evader_outside_w"] for c in p["counterexamples"]):
        assert data["verdict"]["kind"] == "artefact"
    assert set(p["whole_run_refinement"]) == {"dt", "dt/2", "dt/4", "dt/4 exact"}


@pytest.mark.slow
def test_reproduce_verify_quick_every_map(tmp_path):
    data = R.run("verify", tmp_path, quick=True)
    from sims.maps import bundled_maps

    assert [r["map"] for r in data["maps"]] == bundled_maps(large=False)
    for r in data["maps"]:
        assert (tmp_path / r["map"] / "report.md").exists()
