"""Progress within a run (pe_jax.simulate.run's segmented time scan, `simulate`'s bar and log lines)
and the sweep's display (its ETA, its log lines).

The segmented scan must give the kernel's numbers bit for bit. The fast check runs the configuration
of tests/test_cli_runs.py's random-walk runs (spike, random_walk vs static, N = 128, T = 60, 16
segments, as `simulate` runs it) and of tests/test_sweep.py's CHEAP pair (the kernel's whole scan),
so that in a run of the suite both programs are compiled once for all three files. The traced check,
with escapes, S-empty steps, a padded last segment and steps after the last recorded one, is slow.
"""

from __future__ import annotations

import io
import re

import numpy as np
import pytest

import pe_jax.simulate as S
from pe_jax.spec import RunSpec
from pe_jax_cli import main
from sims.sweep import load_geometry
from sims.sweep import run as R

N, T = 128, 60
SPIKE = ["spike", "--vp", "1.5", "--ve", "1", "-n", str(N), "--steps", str(T), "--pursuer", "static"]


def _same(a: dict, b: dict) -> list[str]:
    """The columns in which two runs' dicts differ: shape, dtype or any value (NaN equal to NaN)."""
    bad = []
    for c in sorted(set(a) | set(b)):
        x, y = np.asarray(a.get(c)), np.asarray(b.get(c))
        if x.shape != y.shape or x.dtype != y.dtype or not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
            bad.append(c)
    return bad


# ----------------------------------------------------------------------------------------------
# segments


def test_segment_length():
    L = S.segment_length
    assert L(60, 1, 16) == 4 and L(200, 1, 16) == 10 and L(500, 1, 16) == 25  # divides evenly, ~16 segments
    assert L(199, 1, 16) == 10  # no divisor near 16 segments: the least padding (1 step)
    assert L(58, 2, 5) == 12  # a multiple of the stride: 5 segments of 12, the last padded by 2
    assert L(7, 1, 16) == 1 and L(1, 1, 16) == 1 and L(100, 50, 16) == 50  # fewer steps than segments
    for steps in (1, 2, 9, 60, 61, 97, 500, 1000):
        for unit in (1, 3, 7):
            for segs in (1, 4, 16):
                n = L(steps, unit, segs)
                assert n % unit == 0 and 1 <= -(-steps // n)
                assert -(-steps // n) * n - steps < n  # at most the last segment is padded


@pytest.fixture(scope="module")
def spike_run():
    geom = load_geometry("spike")
    spec = RunSpec(vp=1.5, ve=1.0, steps=T, n=N, evader="random_walk", pursuer="static")
    tensors, _ = S.cached_tensors(geom, spec.vp, spec.ve, field=True)
    return geom, tensors, spec


def test_segmented_run_is_the_kernels_bit_for_bit(spike_run):
    geom, tensors, spec = spike_run
    whole = S.run(geom, tensors, spec)
    steps, chunks = [], []
    cut = S.run(geom, tensors, spec, segments=16, on_steps=lambda d, tot: steps.append((d, tot)),
                on_progress=lambda d, tot: chunks.append((d, tot)))
    assert _same(whole, cut) == []
    # not vacuous: trajectories escape, S empties, the pursuer's slack varies
    assert 0 < whole["escaped"].sum() < N and (whole["s_empty_steps"] > 0).any()
    assert np.isfinite(whole["min_slack"]).any() and whole["start_in_s"].any()
    # on_steps after each of the 15 segments of 4 steps; on_progress after the chunk, as before
    assert steps == [(N * k, N * T) for k in range(4, T + 1, 4)]
    assert chunks == [(N, N)]


@pytest.mark.slow  # compiles five programs of the adversary against the S-set pursuer
def test_segmented_traces_are_the_kernels_bit_for_bit():
    """The adversary against the S-set pursuer at Vp = Ve (escapes, S-empty steps), traced every 2nd
    step over 59 steps in 5 segments of 12 (the last padded by 2 steps; step 59 after the last
    recorded one, in a plain scan as the kernel runs it), in chunks of 16 (a short last chunk)."""
    geom = load_geometry("spike")
    spec = RunSpec(vp=1.0, ve=1.0, steps=59, n=37, seed=3, evader="adversary", pursuer="s_set", trace_stride=2)
    tensors, _ = S.cached_tensors(geom, spec.vp, spec.ve, field=True)
    ta, tb = {}, {}
    a = S.run(geom, tensors, spec, chunk=16, traces=ta)
    b = S.run(geom, tensors, spec, chunk=16, traces=tb, segments=5)
    assert _same(a, b) == [] and _same(ta, tb) == []
    assert 0 < a["escaped"].sum() < spec.n and (a["s_empty_steps"] > 0).any()
    assert ta["E_x"].shape == (spec.n, 1 + 59 // 2) and ta["step"][0].tolist() == list(range(0, 59, 2))
    np.testing.assert_array_equal(ta["E_x"][:, 0], a["E0_x"].astype(ta["E_x"].dtype))
    assert not ta["s_empty"][:, 0].any()


# ----------------------------------------------------------------------------------------------
# simulate's progress


def test_step_report_lines_per_segment_or_per_chunk():
    from pe_jax_cli.common import StepReport

    out = io.StringIO()
    one = StepReport(100, 10, 4096, lines=True, stream=out)  # one chunk: a line per segment
    for k in (3, 6, 9, 10):
        one(100 * k, 1000)
    lines = out.getvalue().splitlines()
    assert len(lines) == 4 and "step 3/10" in lines[0] and "trajectories 0–99 of 100" in lines[0]
    assert lines[-1].startswith("simulate: 100 %") and "eta 0:00:00" in lines[-1]
    out = io.StringIO()
    many = StepReport(10, 4, 4, lines=True, stream=out)  # chunks of 4, 4 and 2 trajectories
    assert many.where(8) == (0, 3, 2) and many.where(16) == (0, 3, 4) and many.where(17) == (4, 7, 0)
    assert many.where(40) == (8, 9, 4)
    for d in range(2, 41, 2):
        many(d, 40)
    lines = out.getvalue().splitlines()
    assert [re.search(r"trajectories (\S+) of", x).group(1) for x in lines] == ["0–3", "4–7", "8–9"]
    assert all("step 4/4" in x for x in lines)


def test_simulate_logs_a_line_per_segment(spike_run, tmp_path, capsys):
    """stderr is not a terminal here: no bar, one line per segment of the one chunk (the programs
    of the segmented test above)."""
    assert main(["simulate", *SPIKE, "-o", str(tmp_path / "run")]) == 0
    err = [x for x in capsys.readouterr().err.splitlines() if x.startswith("simulate:")]
    assert [int(re.search(r"step (\d+)/60", x).group(1)) for x in err] == list(range(4, 61, 4))
    assert "eta" in err[0] and err[-1].startswith("simulate: 100 %")


# ----------------------------------------------------------------------------------------------
# the sweep's display


class _Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


def test_rich_eta_needs_two_updates_within_30_s():
    """Why the sweep's ETA stayed at -:--:--: rich estimates the speed from the updates of its last
    30 s (speed_estimate_period), and points that take longer leave it one update to go on."""
    from rich.progress import Progress

    clock = _Clock()
    progress = Progress(get_time=clock, disable=True)
    task = progress.add_task("sweep", total=5)
    for _ in range(3):
        clock.t += 40.0  # a point every 40 s
        progress.advance(task)
        assert progress.tasks[0].time_remaining is None


def test_sweep_display_eta_and_log_lines(monkeypatch):
    """The display's own ETA (elapsed per point done × points left) appears after the first point
    however long points take, and finer with the executor's chunks; in a log it prints one line per
    point (stderr is not a terminal under pytest)."""
    clock = _Clock()
    monkeypatch.setattr(R.time, "perf_counter", clock)
    out = io.StringIO()
    d = R.Display(True, 5, stream=out)
    assert d.lines and not d.bar
    d.start(1, 4)  # one point reused, four to compute
    assert d.eta() is None and R.clock(d.eta()) == "-:--:--"
    clock.t += 30.0
    d.chunks(2, 8)  # a quarter of the chunks in 30 s
    assert d.eta() == pytest.approx(90.0)
    clock.t += 30.0
    row = {"ratio": 1.2, "evader": "adversary", "pursuer": "s_set", "escape_prob": 0.25, "ci_low": 0.2, "ci_high": 0.3}
    d.advance(row, 60.0)  # the first of four points after 60 s: a quarter, as the chunks said
    d.chunks(4, 8)  # the chunks of half the points
    assert d.eta() == pytest.approx(60.0)
    clock.t += 60.0
    d.advance(row, 60.0)
    line = out.getvalue().splitlines()
    assert len(line) == 2
    assert line[0].startswith("sweep: point 2/5 Vp/Ve = 1.2 adversary vs s_set: P(escape) 0.2500 [0.2000, 0.3000] "
                              "in 60.0 s; 0:01:00 elapsed, eta")
    assert line[1].startswith("sweep: point 3/5") and line[1].endswith("0:02:00 elapsed, eta 0:02:00")
    assert R.clock(3725.4) == "1:02:05" and R.clock(None) == "-:--:--"
    quiet = R.Display(False, 5, stream=out)
    quiet.start(0)
    quiet.advance(row, 1.0)
    assert len(out.getvalue().splitlines()) == 2  # disabled: nothing
