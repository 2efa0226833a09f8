"""The kernel's policies (geodesic="exact", float64) beyond the step-by-step agreement of
tests/test_agreement.py: traces against the reference's, the most urgent threat, Prop. 4.2's runs,
and float32 against float64 per map.

Compiling a configuration costs ~3–10 s on CPU while running 64 trajectories costs ~1 s, so each
configuration is compiled once and run on 64 trajectories (cached below); the float32 comparison
reuses those runs while a fresh process (x64 off) compiles and runs the float32 side.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
from kernel_helpers import RATIO, kernel_for, run_kernel_traced, run_reference, setup, surveilled_starts, trajectory_inputs

import jax

import pe_jax.kernel as K
from pe_jax.spec import RunSpec
from sims.reference import Reference

pytestmark = pytest.mark.x64  # the kernel in float64 against the float64 reference

FIXTURES = ["l_shape", "spike", "zigzag4", "pillar5", "office58"]
PURSUERS = ("s_set", "classic", "follow", "static")
DT = 0.05
N_KERNEL = 64  # trajectories per cached kernel run
#: zigzag4's corridor corners, start to end: the waypoints evader's route
ZIGZAG_ROUTE = ((5.5, 0.5), (5.5, 5.5), (10.5, 5.5), (10.5, 10.5), (14.5, 10.5))


def _inputs(name: str, steps: int, n: int = N_KERNEL):
    return trajectory_inputs(name, steps, n)


def _knobs(evader: str) -> dict:
    return {"waypoints": np.array(ZIGZAG_ROUTE)} if evader == "waypoints" else {}


@lru_cache(maxsize=None)
def _kernel(name: str, pursuer: str, evader: str, steps: int, trace_stride: int = 0, n: int = N_KERNEL):
    """The kernel on the n trajectories of :func:`_inputs`, as NumPy. → (final, trace or None)"""
    E0, P0, h0, z, w = _inputs(name, steps, n)
    final, trace = run_kernel_traced(name, pursuer, E0, P0, z, DT, evader, h0, w=w, trace_stride=trace_stride,
                                     **_knobs(evader))
    return jax.device_get(final), (None if trace is None else jax.device_get(trace))


def _reference(name, pursuer, evader, steps, idx, trace_stride=0):
    E0, P0, h0, z, w = _inputs(name, steps)
    idx = np.asarray(idx)
    return run_reference(name, pursuer, E0[idx], P0[idx], z[idx], DT, evader, h0[idx], w=w[idx],
                         trace_stride=trace_stride, **_knobs(evader))


# ----------------------------------------------------------------------------------------------
# the planning evaders' traces (step-by-step agreement of every pair: tests/test_agreement.py)


PLANNERS = [  # (map, pursuer, evader, trajectories, steps, trace stride)
    ("zigzag4", "follow", "rvg_tour", 8, 100, 7),
]


@pytest.mark.slow  # 18 s; tests/test_agreement.py compares stride-1 traces step by step in CI
def test_traces():
    name, pursuer, evader, n, steps, stride = PLANNERS[0]
    final, trace = _kernel(name, pursuer, evader, steps, stride)
    rows = steps // stride
    for f in ("E", "P", "threat", "t_e", "t_pe"):
        shape = np.asarray(getattr(trace, f)).shape
        assert shape[:2] == (N_KERNEL, rows), (f, shape)
    assert np.asarray(trace.E).shape[2:] == np.asarray(trace.P).shape[2:] == (2,)
    assert np.asarray(trace.threat).dtype.kind == "i"
    # one trajectory that escapes within the trace (rows after the escape repeat the frozen state)
    # and one that does not, row by row against the reference's trace
    esc = np.asarray(final.escape_step)[:n]
    assert ((esc > 0) & (esc < steps - stride)).any() and (esc < 0).any()
    picks = sorted({int(np.argmax((esc > 0) & (esc < steps - stride))), int(np.argmax(esc < 0))})
    refs = _reference(name, pursuer, evader, steps, picks, trace_stride=stride)
    scale = setup(name)[0].spec.tol.scale
    for i, r in zip(picks, refs):
        tr = r["trace"]
        assert r["escape_step"] == esc[i]
        np.testing.assert_allclose(np.asarray(trace.E)[i], tr["E"], atol=1e-9 * scale, rtol=0)
        np.testing.assert_allclose(np.asarray(trace.P)[i], tr["P"], atol=1e-9 * scale, rtol=0)
        np.testing.assert_array_equal(np.asarray(trace.threat)[i], tr["threat"])
        for f in ("t_e", "t_pe"):
            k, ref = np.asarray(getattr(trace, f))[i], tr[f]
            assert (np.isinf(k) == np.isinf(ref)).all(), f
            fin = np.isfinite(ref)
            np.testing.assert_allclose(k[fin], ref[fin], atol=1e-9, rtol=0)
        assert np.isfinite(tr["t_e"]).any()  # some row has a threat: the times are compared
        if esc[i] > 0:
            after = slice(esc[i] // stride, rows)
            assert (np.asarray(trace.E)[i, after] == np.asarray(final.E)[i]).all()


def test_most_urgent_matches_the_reference():
    # the trace's threat and times at t = 0 of the spike scenario (thesis Table 4.1: threat (b, ccw)
    # = 0, t_e = t_pe = 2) and at random surveilled states, against Reference.most_urgent
    g, res, t = setup("spike")
    sc = g.spec.scenario("slower_evader")
    spec = RunSpec(vp=sc.vp, ve=sc.ve, dt=DT, steps=1, geodesic="exact")
    cfg, prm = kernel_for(g, t, spec)
    E, P = surveilled_starts(g, 31, seed=11)
    E, P = np.vstack([sc.evader, E]), np.vstack([sc.pursuer, P])
    idx, t_e, t_pe = jax.device_get(jax.jit(jax.vmap(lambda e, p: K.most_urgent(cfg, prm, t, e, p)))(E, P))
    assert int(idx[0]) == 0
    assert float(t_e[0]) == pytest.approx(2.0, abs=1e-9) and float(t_pe[0]) == pytest.approx(2.0, abs=1e-9)
    ref = Reference(g, res, spec)
    for i in range(len(E)):
        r_idx, r_te, r_tpe = ref.most_urgent(E[i], P[i])
        assert int(idx[i]) == r_idx, i
        for k, r in ((t_e[i], r_te), (t_pe[i], r_tpe)):
            assert (math.isinf(k) and math.isinf(r)) or abs(k - r) <= 1e-9, (i, k, r)
    assert (idx >= 0).sum() > 1  # not vacuous


# ----------------------------------------------------------------------------------------------
# thesis Prop. 4.2 and the L-shape


def _spike_scenario_run(pursuer: str, steps: int):
    """The spike scenario (Ve = 1, Vp = 5√2/4, dt = 0.05), adversary evader, tiled over the batch so
    that it shares the compiled configuration of the agreement runs. → (kernel final, reference run)"""
    g, _, _ = setup("spike")
    sc = g.spec.scenario("slower_evader")
    assert math.isclose(sc.vp, 5 * math.sqrt(2) / 4) and sc.ve == 1.0 and math.isclose(RATIO["spike"], sc.vp)
    E0, P0 = np.tile(sc.evader, (N_KERNEL, 1)), np.tile(sc.pursuer, (N_KERNEL, 1))
    z = np.zeros((N_KERNEL, steps))
    final, _ = run_kernel_traced("spike", pursuer, E0, P0, z, DT, "adversary", np.zeros(N_KERNEL), w=z)
    ref = run_reference("spike", pursuer, E0[:1], P0[:1], z[:1], DT, "adversary", vp=sc.vp)[0]
    return jax.device_get(final), ref


@pytest.mark.slow  # the CI run asserts these escape steps in tests/test_reproduce.py (the prop-4.2 bracket)
@pytest.mark.parametrize("steps", [100, 300])
def test_prop_4_2_adversary_escapes_the_classic_pursuer(steps):
    final, ref = _spike_scenario_run("classic", steps)
    esc = np.asarray(final.escape_step)
    print(f"adversary vs classic on spike: kernel escape step {esc[0]}, reference {ref['escape_step']}")
    assert (esc == esc[0]).all()
    assert esc[0] > 0 and esc[0] == ref["escape_step"]  # 46 at dt = 0.05


@pytest.mark.slow  # as above: tests/test_reproduce.py asserts the holding bracket in the CI run
@pytest.mark.parametrize("steps", [100, 300])
def test_prop_4_2_adversary_against_the_s_set_pursuer(steps):
    # recorded, not promised by the design: on both the kernel and the reference the adversary does
    # not escape the S-set pursuer within 300 steps, although S is empty on most steps (reference:
    # 69 of 100, 169 of 300; min slack −0.0743): asserted as "kernel = reference"
    final, ref = _spike_scenario_run("s_set", steps)
    print(f"adversary vs s_set on spike, {steps} steps: kernel escape step {int(final.escape_step[0])}, "
          f"S-empty steps {int(final.s_empty_steps[0])}, min slack {float(final.min_slack[0]):.6g}; reference "
          f"escape step {ref['escape_step']}, S-empty steps {ref['s_empty_steps']}, min slack {ref['min_slack']:.6g}")
    assert int(final.escape_step[0]) == ref["escape_step"]
    assert int(final.s_empty_steps[0]) == ref["s_empty_steps"]
    assert float(final.min_slack[0]) == pytest.approx(ref["min_slack"], abs=1e-9)


@pytest.mark.slow  # 15 s
def test_l_shape_static_pursuer_at_the_reflex_vertex_never_loses_the_adversary():
    g, _, _ = setup("l_shape")
    E0, _ = surveilled_starts(g, 32, seed=9)
    P0 = np.tile([1.0, 1.0], (32, 1))
    z = np.zeros((32, 300))
    final, _ = run_kernel_traced("l_shape", "static", E0, P0, z, DT, "adversary")
    assert not np.asarray(final.escaped).any()
    assert (np.asarray(final.P) == [1.0, 1.0]).all()
    # the adversary is not idle: it moves (to the pursuer's vertex, as the reference's does)
    assert (np.linalg.norm(np.asarray(final.E) - E0, axis=1) > 0.5).any()


# ----------------------------------------------------------------------------------------------
# float32 (x64 off, in a fresh process that compiles while this one runs the other tests)


#: (map, pursuer, evader, steps, measured share of equal escape flags float32 vs float64 over 64 trajectories)
#: (measured 2026-12: escape steps equal on 82.8 / 90.6 / 92.2 / 98.4 %; a random walk's escape step is
#: chaotic in the rounding, its flag much less so)
F32_CASES = [("l_shape", "static", "random_walk", 100, 0.953), ("spike", "classic", "adversary", 100, 0.953),
             ("zigzag4", "s_set", "adversary", 100, 0.953), ("pillar5", "s_set", "random_walk", 100, 1.0)]
F32_MARGIN = 0.05  # the rate may fall this far below its measured value (a few trajectories of 64)
F32_TEST = "test_float32_escape_flags_agree_with_float64"

_F32_SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np
    import jax
    assert not jax.config.jax_enable_x64
    sys.path.insert(0, "tests")
    from helpers import geometry
    import pe_jax.kernel as K, pe_jax.tensors as PT
    from pe_jax.spec import RunSpec
    from precompute import omega as O, tensors as T
    out = {}
    for case in json.loads(sys.argv[1]):
        d = np.load(case["npz"])
        g = geometry(case["name"])
        t = PT.to_device(T.build_tensors(g, O.compute_omega(g, case["ratio"])))
        spec = RunSpec(vp=case["ratio"], ve=1.0, dt=case["dt"], steps=d["z"].shape[1], pursuer=case["pursuer"],
                       evader=case["evader"], geodesic="exact")
        prm = spec.kernel_params(g.spec.tol.scale, np.float32)
        cfg = spec.kernel_config(t)
        f32 = lambda x: np.asarray(x, np.float32)
        s0 = K.initial_state(f32(d["E0"]), f32(d["P0"]), f32(d["h0"]))
        final, _ = K.simulate_batch_with_noise(cfg, prm, t, s0, f32(d["z"]), f32(d["w"]))
        assert final.E.dtype == np.float32
        out[case["name"]] = np.asarray(final.escape_step).tolist()
    print(json.dumps(out))
""")


class _Float32Job:
    """The float32 kernel on F32_CASES' inputs in a fresh process (x64 off), started early so that it
    compiles while this process compiles and runs the other tests (the machine has two cores)."""

    def __init__(self, tmp: Path, names: set[str]):
        cases = []
        for name, pursuer, evader, steps, _ in (c for c in F32_CASES if c[0] in names):
            E0, P0, h0, z, w = _inputs(name, steps)
            npz = tmp / f"{name}.npz"
            np.savez(npz, E0=E0, P0=P0, h0=h0, z=z, w=w)
            cases.append({"name": name, "pursuer": pursuer, "evader": evader, "ratio": RATIO[name], "dt": DT,
                          "npz": str(npz)})
        env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
        root = Path(__file__).resolve().parent.parent
        self._out, self._err = open(tmp / "stdout", "w+"), open(tmp / "stderr", "w+")
        self.proc = subprocess.Popen([sys.executable, "-c", _F32_SCRIPT, json.dumps(cases)], stdout=self._out,
                                     stderr=self._err, text=True, env=env, cwd=root)
        self._result = None

    def result(self) -> dict:
        if self._result is None:
            rc = self.proc.wait(timeout=600)
            self._out.seek(0)
            self._err.seek(0)
            if rc != 0:
                raise RuntimeError(f"the float32 process failed ({rc}):\n{self._err.read()}")
            self._result = json.loads(self._out.read().strip().splitlines()[-1])
        return self._result

    def close(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._out.close()
        self._err.close()


@pytest.fixture(scope="module", autouse=True)
def float32_job(request, tmp_path_factory):
    """Starts the float32 process at the module's first test, if its test is selected."""
    names = {item.callspec.params["case"][0] for item in request.session.items
             if getattr(item, "originalname", None) == F32_TEST}
    if not names:
        yield None
        return
    job = _Float32Job(tmp_path_factory.mktemp("float32"), names)  # only the selected cases
    yield job
    job.close()


#: in CI: spike (the others with -m slow: the float32 process costs ~15 s a case)
F32_CI = ("spike",)


@pytest.mark.parametrize("case", [c if c[0] in F32_CI else pytest.param(c, marks=pytest.mark.slow) for c in F32_CASES],
                         ids=[c[0] for c in F32_CASES])
def test_float32_escape_flags_agree_with_float64(case, float32_job):
    # measured (64 trajectories × 100 steps): spike classic/adversary 93.8 % (33 escapes in float32, 35 in
    # float64); zigzag4 s_set/adversary 98.4 % (36 against 35). With the float64 angle tolerance (1e-9
    # rad) in float32 too, zigzag4 gave 46.9 %: rounding steps land on sector boundaries.
    name, pursuer, evader, steps, measured = case
    final, _ = _kernel(name, pursuer, evader, steps)
    s64 = np.asarray(final.escape_step)
    s32 = np.asarray(float32_job.result()[name])
    e64, e32 = s64 > 0, s32 > 0
    rate = (e64 == e32).mean()
    print(f"float32 vs float64, {name}/{pursuer}/{evader}: escape flags agree on {rate:.1%}, escape steps on "
          f"{(s64 == s32).mean():.1%} ({e32.sum()} float32 / {e64.sum()} float64 escapes of {len(e64)})")
    assert e64.any(), "vacuous: no escape in float64"
    assert rate >= measured - F32_MARGIN
