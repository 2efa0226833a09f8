"""pe_jax.simulate.run with several local devices: the trajectory axis sharded over a 1-D mesh.

JAX fixes its device count when it starts, so the check runs in a subprocess with two CPU devices
(XLA_FLAGS=--xla_force_host_platform_device_count=2): the sharded run (37 trajectories: padded to 38)
must equal the run on one of those devices, traces included, and its batches must really span both.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

SCRIPT = r"""
import json, sys
import jax
import numpy as np
import pe_jax.kernel as K
import pe_jax.simulate as S
from pe_jax.spec import RunSpec
from sims.sweep import load_geometry

geom = load_geometry("l_shape")
spec = RunSpec(vp=1.0, ve=1.0, dt=0.05, steps=20, n=37, seed=3, evader="random_walk", pursuer="static",
               trace_stride=5)
tensors, _ = S.cached_tensors(geom, spec.vp, spec.ve)
seen = []
real = K.simulate_batch

def spy(cfg, prm, t, s0, keys):
    final, trace = real(cfg, prm, t, s0, keys)
    seen.append([len(s0.E.sharding.device_set), len(keys.sharding.device_set), len(final.E.sharding.device_set),
                 int(keys.shape[0])])
    return final, trace

K.simulate_batch = spy
tr_many, tr_one = {}, {}
many = S.run(geom, tensors, spec, traces=tr_many)
one = S.run(geom, tensors, spec, traces=tr_one, devices=jax.devices()[:1])
same = all(np.array_equal(many[c], one[c]) for c in S.RESULT_COLUMNS)
same_traces = all(np.array_equal(tr_many[c], tr_one[c], equal_nan=True) for c in S.TRACE_COLUMNS)
print(json.dumps({"devices": len(jax.devices()), "seen": seen, "same": same, "same_traces": same_traces,
                  "rows": len(many["escaped"]), "trace_rows": len(tr_many["E_x"])}))
"""


def test_sharded_run_equals_one_device():
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2", "JAX_PLATFORMS": "cpu"}
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, cwd=root,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    got = json.loads(done.stdout.strip().splitlines()[-1])
    assert got["devices"] == 2
    assert got["seen"] == [[2, 2, 2, 38], [1, 1, 1, 37]]  # sharded over both (padded to 38), then on one
    assert got["same"] and got["same_traces"]
    assert got["rows"] == got["trace_rows"] == 37
