"""`pe-jax precompute`, `simulate` and `bench` end to end on small runs."""

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from pe_jax_cli import main
from sims.stats import wilson_interval
from sims.sweep.tables import different_columns


def test_wilson_interval():
    lo, hi = wilson_interval(0, 100)
    assert lo == pytest.approx(0.0, abs=1e-12) and 0.03 < hi < 0.04
    lo, hi = wilson_interval(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-3) and hi == pytest.approx(0.5962, abs=1e-3)


def test_precompute_then_simulate(tmp_path, capsys):
    npz = tmp_path / "spike.npz"
    assert main(["precompute", "spike", "--vp", "1.5", "--ve", "1", "-o", str(npz)]) == 0
    assert main(["precompute", "spike", "--vp", "1.5", "--ve", "1", "-o", str(npz)]) == 2  # no overwrite
    assert "--force" in capsys.readouterr().err
    out = tmp_path / "run"
    args = ["simulate", "spike", "--vp", "1.5", "--ve", "1", "--tensors", str(npz), "-n", "40", "--steps", "30",
            "--seed", "3", "-o", str(out)]
    assert main(args) == 0
    table = pq.read_table(out / "trajectories.parquet").to_pydict()
    assert len(table["escaped"]) == 40
    summary = json.loads((out / "summary.json").read_text())
    for key in ("map_sha256", "pe_jax_version", "parameters", "seed", "escape_prob", "ci_low", "ci_high",
                "time_to_escape", "s_empty_rate"):
        assert key in summary
    assert summary["ci_low"] <= summary["escape_prob"] <= summary["ci_high"]
    # the same seed gives the same table
    assert main(args[:-1] + [str(tmp_path / "again")]) == 0
    again = pq.read_table(tmp_path / "again" / "trajectories.parquet").to_pydict()
    assert not different_columns(again, table)  # NaN (no escape: slack_before_escape) equals NaN
    # stale tensors are refused with a clear message
    assert main(["simulate", "spike", "--vp", "2", "--ve", "1", "--tensors", str(npz), "-o", str(tmp_path / "x")]) == 2
    assert "stale" in capsys.readouterr().err


def test_simulate_scenario_csv_and_bad_input(tmp_path, capsys):
    out = tmp_path / "csv"
    assert main(["simulate", "l_shape", "--scenario", "default", "--pursuer", "static", "-n", "8", "--steps", "20",
                 "--csv", "-o", str(out)]) == 0
    lines = (out / "trajectories.csv").read_text().splitlines()
    assert len(lines) == 9 and lines[0].startswith("trajectory,escaped")
    assert main(["simulate", "l_shape", "--scenario", "nope", "-o", str(tmp_path / "y")]) == 2
    assert "unknown scenario" in capsys.readouterr().err
    with pytest.raises(SystemExit) as bad:  # argparse: "argument --vp: '-1' is not a positive number"
        main(["simulate", "l_shape", "--vp", "-1", "--ve", "1", "-o", str(tmp_path / "z")])
    assert bad.value.code == 2
    assert "positive" in capsys.readouterr().err


def test_bench_json(capsys):
    assert main(["bench", "spike", "--n", "64", "--steps", "5", "--repeats", "1", "--ref-steps", "3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("updates_per_s", "reference_updates_per_s", "ratio", "compile_s", "peak_rss_mb", "n", "steps", "xla_flags",
                "start_s", "start_ms_per_trajectory", "step_updates_per_s"):
        assert key in out
    assert out["updates_per_s"] > 0 and np.isfinite(out["ratio"])
    # the run is its start's accounting and then the steps: without the start, the rate is higher
    assert 0 < out["start_s"] < out["run_s"] and out["step_updates_per_s"] > out["updates_per_s"]


@pytest.mark.slow  # simulate, sweep and bench run float32 in the test process now (x64 only by marker)
def test_float32_kernel_in_a_fresh_process(tmp_path):
    """The default (float32) kernel path, in its own process: other tests switch JAX to x64."""
    import os
    import subprocess
    import sys

    import pe_jax
    from precompute.machine import usable_cores

    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    # as users run it: pe_jax's one CPU device per core, not the suite's one device
    env["XLA_FLAGS"] = pe_jax.with_host_devices(env.get("XLA_FLAGS", ""), None)
    cmd = [sys.executable, "-m", "pe_jax_cli", "bench", "zigzag4", "--n", "32", "--steps", "10", "--repeats", "1",
           "--ref-steps", "2", "--json"]
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["dtype"] == "float32" and out["updates_per_s"] > 0
    # zigzag4's tensors fit the replica budget: the batch is sharded over every core's device (where
    # its 32 trajectories split evenly)
    cores = usable_cores()
    assert out["devices"] == (cores if 32 % cores == 0 else 1)
    from importlib.metadata import version

    flag = pe_jax.XLA_DEFAULTS.get(".".join(version("jaxlib").split(".")[:2]))
    if flag:
        assert flag in out["xla_flags"]


# the traced waypoints run of tests/test_cli_runs.py (its programs compile once per session): a static
# pursuer at (0, 0) on spike, the evader from (−2.2, 0) through (2, 0) to (0, 3), traced every 7 steps
