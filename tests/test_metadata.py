"""Every results table says where it comes from: the map's SHA-256, the pe-jax version, the starts and
the geodesic mode (sims.stats.provenance) in summary.csv rows, in the Parquet tables' schema metadata
of `simulate` and `sweep`, and in summary.json, which also names the JAX version and the interval.

The `simulate` run is the configuration of tests/test_cli_runs.py's random-walk runs (compiled once
per session); the sweep's checks are in tests/test_sweep.py, on its module sweep.
"""

from __future__ import annotations

import json

import jax
import pyarrow.parquet as pq

import pe_jax
from pe_jax.spec import RunSpec
from pe_jax_cli import main
from sims.maps import resolve_map
from sims.stats import INTERVAL, PROVENANCE_KEYS, provenance, starts_label, table_metadata

SPIKE = ["spike", "--vp", "1.5", "--ve", "1", "-n", "128", "--steps", "60", "--pursuer", "static"]


def test_starts_label_and_provenance():
    spec = RunSpec(vp=1.5, ve=1.0)
    assert starts_label(spec) == "random" and starts_label(spec.replace(starts="guarded")) == "guarded"
    assert starts_label(spec.replace(scenario="slower_evader")) == "scenario slower_evader"
    assert starts_label(spec.replace(start=((-2.2, 0.0), (0.0, 0.5)))) == "fixed -2.2,0,0,0.5"
    p = provenance(spec.replace(geodesic="exact"), "spike", "ab" * 32)
    assert tuple(p) == PROVENANCE_KEYS
    assert p == {"map": "spike", "map_sha256": "ab" * 32, "pe_jax_version": pe_jax.__version__, "starts": "random",
                 "geodesic": "exact"}
    meta = table_metadata(spec, "spike", "ab" * 32, jax_version="0.1")
    assert all(isinstance(k, str) and isinstance(v, str) for k, v in meta.items())  # as Parquet stores them
    assert json.loads(meta["parameters"]) == json.loads(json.dumps(spec.as_dict())) and meta["seed"] == "0"
    assert meta["jax_version"] == "0.1" and meta["geodesic"] == "field"


def test_simulate_outputs_carry_the_provenance(tmp_path):
    out = tmp_path / "run"
    assert main(["simulate", *SPIKE, "--starts", "random", "-o", str(out)]) == 0
    sha = resolve_map("spike").sha256
    summary = json.loads((out / "summary.json").read_text())
    want = {"map": "spike", "map_sha256": sha, "pe_jax_version": pe_jax.__version__, "starts": "random",
            "geodesic": "field"}
    assert {k: summary[k] for k in want} == want
    assert summary["jax_version"] == jax.__version__ and summary["interval"] == INTERVAL == "Wilson score, 95 %"
    meta = {k.decode(): v.decode() for k, v in pq.read_schema(out / "trajectories.parquet").metadata.items()}
    assert {k: meta[k] for k in want} == want
    assert meta["jax_version"] == jax.__version__ and meta["seed"] == "0"
    assert json.loads(meta["parameters"]) == summary["parameters"]
