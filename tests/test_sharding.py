"""pe_jax.simulate.run with several local devices: the trajectory axis sharded over a 1-D mesh.

JAX fixes its device count when it starts, so each check runs in a subprocess with two CPU devices
(XLA_FLAGS=--xla_force_host_platform_device_count=2): the sharded run (an odd number of trajectories:
padded to the next even one) must equal the run on one of those devices, traces included, and its
batches must really span both. Two cases: l_shape, random_walk vs a static pursuer (the cheapest pair
to compile), and spike, the adversary against the S-set pursuer with field geodesics at Vp = Ve, where
trajectories escape, S empties and both players move: the case the sharding must not change.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pe_jax import with_host_devices

SCRIPT = r"""
import json, sys
import jax
import numpy as np
import pe_jax.kernel as K
import pe_jax.simulate as S
from pe_jax.spec import RunSpec
from sims.sweep import load_geometry

case = json.loads(sys.argv[1])
geom = load_geometry(case.pop("map"))
spec = RunSpec(**case)
tensors, _ = S.cached_tensors(geom, spec.vp, spec.ve, field=spec.geodesic == "field")
seen = []
real = K.rollout_batch

def spy(cfg, prm, t, s0, keys):
    final, trace = real(cfg, prm, t, s0, keys)
    seen.append([len(s0.E.sharding.device_set), len(keys.sharding.device_set), len(final.E.sharding.device_set),
                 int(keys.shape[0])])
    return final, trace

K.rollout_batch = spy
tr_many, tr_one = {}, {}
many = S.run(geom, tensors, spec, traces=tr_many)
one = S.run(geom, tensors, spec, traces=tr_one, devices=jax.devices()[:1])

def eq(a, b):  # elementwise equality, nan equal to nan
    return (a == b) | (np.isnan(a) & np.isnan(b)) if a.dtype.kind == "f" else a == b

def gap(a, b):  # the largest difference where two columns differ (inf: a discrete column differs)
    d = np.abs(a.astype(np.float64) - b) if a.dtype.kind == "f" else np.full(a.shape, np.inf)
    return float(np.nan_to_num(np.where(eq(a, b), 0.0, d), nan=np.inf).max(initial=0.0))

differ = [c for c in S.RESULT_COLUMNS if not eq(many[c], one[c]).all()]
differ_traces = [c for c in S.TRACE_COLUMNS if not eq(tr_many[c], tr_one[c]).all()]
gaps = {c: gap(many[c], one[c]) for c in differ}
gaps.update({"trace " + c: gap(tr_many[c], tr_one[c]) for c in differ_traces})
moved_e = np.hypot(many["E_x"] - many["E0_x"], many["E_y"] - many["E0_y"])
moved_p = np.hypot(many["P_x"] - many["P0_x"], many["P_y"] - many["P0_y"])
rows_differ = int((~np.all([eq(many[c], one[c]) for c in S.RESULT_COLUMNS], axis=0)).sum())
print(json.dumps({"devices": len(jax.devices()), "seen": seen, "differ": differ, "differ_traces": differ_traces,
                  "gaps": gaps, "rows_differ": rows_differ,
                  "rows": len(many["escaped"]), "trace_rows": len(tr_many["E_x"]),
                  "escaped": int(many["escaped"].sum()), "s_empty": int((many["s_empty_steps"] > 0).sum()),
                  "e_moved": int((moved_e > 0.5).sum()), "p_moved": int((moved_p > 0.5).sum()),
                  "threats": int((tr_many["threat"] >= 0).sum())}))
"""


def _sharded_vs_one(**case) -> dict:
    flags = with_host_devices(os.environ.get("XLA_FLAGS", ""), 2)  # the suite's other flags too
    env = {**os.environ, "XLA_FLAGS": flags, "JAX_PLATFORMS": "cpu"}
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run([sys.executable, "-c", SCRIPT, json.dumps(case)], capture_output=True, text=True, env=env,
                          cwd=root, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    got = json.loads(done.stdout.strip().splitlines()[-1])
    assert got["devices"] == 2
    return got


@pytest.mark.slow  # the CI run shards the harder case below (s_set, field, adversary)
def test_sharded_run_equals_one_device():
    got = _sharded_vs_one(map="l_shape", vp=1.0, ve=1.0, dt=0.05, steps=20, n=37, seed=3, evader="random_walk",
                          pursuer="static", trace_stride=5)
    assert got["seen"] == [[2, 2, 2, 38], [1, 1, 1, 37]]  # sharded over both (padded to 38), then on one
    assert got["rows"] == got["trace_rows"] == 37
    # positions bit for bit (a static pursuer: only moves and checks); the min slack, which every
    # pursuer now reports, to float32 rounding (measured 1.2e-7, traced 2.4e-7, as users compiled)
    assert not {"E_x", "E_y", "P_x", "P_y"} & set(got["differ"]), got["gaps"]
    differ = set(got["differ"]) | {"trace " + c for c in got["differ_traces"]}
    assert not differ & set(DISCRETE), got["gaps"]
    assert all(g <= 1e-5 for g in got["gaps"].values()), got["gaps"]


#: Columns that are decisions or counts (escape, line of sight, S-empty steps, the traced threat): the
#: sharded run must take every decision the one-device run takes.
DISCRETE = ("escaped", "escape_step", "los_lost_step", "first_s_empty_step", "s_empty_steps", "E0_x", "E0_y",
            "P0_x", "P0_y", "start_in_s", "first_s_empty_cause", "escape_kind", "escape_region", "in_s_before_escape",
            "trace threat", "trace s_empty")


@pytest.fixture(scope="module")
def s_set_case():
    """spike at Vp = Ve, the adversary against the S-set pursuer with field geodesics, uniform starts
    with surveillance holding, 60 steps, 21 trajectories (padded to 22 for two devices), traces every 3
    steps: measured 5 of 21 escape, 14 have S-empty steps, every evader and pursuer moves more than 0.5."""
    return _sharded_vs_one(map="spike", vp=1.0, ve=1.0, dt=0.05, steps=60, n=21, seed=3, evader="adversary",
                           pursuer="s_set", geodesic="field", trace_stride=3)


def test_sharded_s_set_field_adversary_matches_one_device(s_set_case):
    got = s_set_case
    print(got)
    assert got["seen"] == [[2, 2, 2, 22], [1, 1, 1, 21]]
    assert got["rows"] == got["trace_rows"] == 21
    # not vacuous: some escape and some do not, S empties on some, both players move, threats are traced
    assert 0 < got["escaped"] < 21 and got["s_empty"] > 0
    assert got["e_moved"] >= 10 and got["p_moved"] >= 10 and got["threats"] > 0
    # every decision the same; positions, slacks and threat times the same to float32 rounding, for
    # a backend that rounds the two shapes apart (measured as users compiled before the adversary's
    # view was computed once: E 6.0e-7, min_slack 7.2e-7, traced t_e and slack 1.2e-6; spike spans about 10)
    differ = set(got["differ"]) | {"trace " + c for c in got["differ_traces"]}
    assert not differ & set(DISCRETE), got["gaps"]
    assert all(g <= 1e-5 for g in got["gaps"].values()), got["gaps"]


def test_sharded_s_set_field_adversary_bit_identical(s_set_case):
    """Bit for bit, traces included, as the suite compiles and as users do (PE_JAX_TEST_XLA_OPT=1).
    Until the adversary computed its evader view once, LLVM's code for the duplicated view at the
    per-device shape rounded differently as users compiled (last bits on 3 of 21 trajectories)."""
    assert s_set_case["differ"] == [] and s_set_case["differ_traces"] == [], s_set_case["gaps"]
