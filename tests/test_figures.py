"""sims.figures: threat-time curves, S-set snapshots and the animation of a run; s_set_mask agrees
with the kernel's own S-set decision."""

from __future__ import annotations

import sys

import numpy as np
import pytest
import shapely

from precompute.errors import PeJaxError

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _is_png(path) -> bool:
    data = path.read_bytes()
    return len(data) > 1000 and data[:8] == PNG_MAGIC


@pytest.fixture(scope="module")
def zz(geometry):
    """One small run on zigzag4: 8 random-walk trajectories, 60 steps, traced every step."""
    from pe_jax.simulate import kernel_setup, map_tensors, start_states
    from pe_jax.spec import RunSpec
    from sims.figures import paths_from_traces, run_one

    geom = geometry("zigzag4")
    spec = RunSpec(vp=1.2, ve=1.0, dt=0.1, steps=60, n=8, seed=3, evader="random_walk", pursuer="s_set",
                   n_headings=16)
    tensors, _ = map_tensors(geom, spec.vp, spec.ve)
    results, E_path, P_path, traces = run_one(geom, tensors, spec)
    t, cfg, prm, _ = kernel_setup(geom, tensors, spec)
    E0, P0 = start_states(geom, spec)
    E_all, P_all = paths_from_traces(traces, E0, P0)
    return dict(geom=geom, spec=spec, tensors=tensors, results=results, E=E_path, P=P_path, traces=traces,
                t=t, cfg=cfg, prm=prm, E_all=E_all, P_all=P_all)


def test_run_one_paths_follow_the_run(zz):
    spec, res, tr = zz["spec"], zz["results"], zz["traces"]
    assert zz["E"].shape == zz["P"].shape == (spec.steps + 1, 2)
    assert tr["t_e"].shape == (spec.n, len(tr["step"][0]) if "step" in tr else spec.steps)
    np.testing.assert_array_equal(zz["E_all"][0], zz["E"])
    np.testing.assert_allclose(zz["E_all"][:, -1], np.stack([res["E_x"], res["E_y"]], -1), atol=1e-6)
    np.testing.assert_allclose(zz["P_all"][:, -1], np.stack([res["P_x"], res["P_y"]], -1), atol=1e-6)
    # the starts are the run's own: the first step moves each player by at most its speed · Δt
    tol = 1e-5
    assert (np.linalg.norm(zz["E_all"][:, 1] - zz["E_all"][:, 0], axis=-1) <= spec.ve * spec.dt + tol).all()
    assert (np.linalg.norm(zz["P_all"][:, 1] - zz["P_all"][:, 0], axis=-1) <= spec.vp * spec.dt + tol).all()
    W = zz["geom"].spec.polygon
    assert shapely.intersects_xy(W, *zz["E"].T).all() and shapely.intersects_xy(W, *zz["P"].T).all()


def test_s_set_mask_agrees_with_the_kernel(zz):
    """At every step of the trajectories with and without S-empty steps: the mask at the pursuer's
    candidates is the kernel's own in-S decision (reply_context + judge), and the chosen candidate
    P_k is in S(E_k, P_{k−1}) exactly when the step was not S-empty."""
    from functools import partial

    import jax

    import pe_jax.kernel as K
    from sims.figures import s_set_mask, s_set_values

    @partial(jax.jit, static_argnums=0)
    def decide(cfg, prm, t, P_prev, E_new):
        def one(p, e):
            ctx = K.reply_context(cfg, prm, t, p)
            ok, slack = K.judge(cfg, prm, t, ctx, e)
            return ctx.cands, ok, slack

        return jax.vmap(one)(P_prev, E_new)

    t, cfg, prm, res = zz["t"], zz["cfg"], zz["prm"], zz["results"]
    W, tol = zz["geom"].spec.polygon, float(prm.tol)
    dtype = np.asarray(t.reflex_xy).dtype
    empty_traj = int(np.argmax(res["s_empty_steps"]))
    assert res["s_empty_steps"][empty_traj] > 0 and res["s_empty_steps"][0] == 0
    seen = {True: 0, False: 0}
    for i in (0, empty_traj):
        E, P = zz["E_all"][i], zz["P_all"][i]
        last = res["escape_step"][i] if res["escape_step"][i] > 0 else len(E) - 1
        ks = np.arange(1, last + 1)
        cands, region_ok, slack = (np.asarray(a) for a in decide(cfg, prm, t, P[ks - 1].astype(dtype),
                                                                  E[ks].astype(dtype)))
        in_s = region_ok & (slack >= -tol)
        assert (~in_s.any(axis=1)).sum() == res["s_empty_steps"][i]
        for j in range(0, len(ks), 3):  # every third step through s_set_mask
            k = ks[j]
            c = cands[j].astype(np.float64)
            _, ok2, slack2 = s_set_values(t, cfg, prm, E[k], P[k - 1], c[:, 0], c[:, 1], polygon=W)
            np.testing.assert_array_equal(ok2, region_ok[j])
            fin = np.isfinite(slack[j])
            np.testing.assert_array_equal(np.isfinite(slack2), fin)
            np.testing.assert_allclose(slack2[fin], slack[j][fin], atol=1e-4)
            clear = np.abs(slack[j] + tol) > 1e-4  # away from the decision boundary
            got = s_set_mask(t, cfg, prm, E[k], P[k - 1], c[:, 0], c[:, 1], polygon=W)
            np.testing.assert_array_equal(got[clear], in_s[j][clear])
            chosen = s_set_mask(t, cfg, prm, E[k], P[k - 1], P[k, :1], P[k, 1:], polygon=W)[0]
            assert chosen == in_s[j].any(), f"trajectory {i}, step {k}"
            seen[bool(chosen)] += 1
    assert seen[True] and seen[False]


def test_s_set_mask_is_false_outside_w(zz):
    from sims.figures import free_space, grid_over, s_set_mask

    geom, t, cfg, prm = zz["geom"], zz["t"], zz["cfg"], zz["prm"]
    W = geom.spec.polygon
    rebuilt = free_space(t)
    assert abs(rebuilt.area - W.area) < 1e-4 * W.area and rebuilt.symmetric_difference(W).area < 1e-4
    X, Y = grid_over(geom, 60)
    E, P = zz["E"][0], zz["P"][0]
    mask = s_set_mask(t, cfg, prm, E, P, X, Y)  # polygon rebuilt from the tensors
    inside = shapely.intersects_xy(W, X, Y)
    assert mask.shape == X.shape and not (mask & ~inside).any() and mask.any()
    out = s_set_mask(t, cfg, prm, E, P, np.array([3.0, -1.0, 20.0]), np.array([3.0, 0.5, 5.0]), polygon=W)
    assert not out.any()


def test_plot_threat_times_both_modes(zz, tmp_path):
    from sims.figures import plot_threat_times

    tr, dt, esc = zz["traces"], zz["spec"].dt, zz["results"]["escape_step"]
    a = plot_threat_times(tr, dt, tmp_path / "one.png", trajectory=0, escape_step=esc)
    b = plot_threat_times(tr, dt, tmp_path / "band.png", escape_step=esc)
    c = plot_threat_times(tr, dt, tmp_path / "noesc.png", title="no escape marks")
    assert _is_png(a) and _is_png(b) and _is_png(c)
    # everyone escaped at step 1: the band has nothing left after it, and still draws
    d = plot_threat_times(tr, dt, tmp_path / "all.png", escape_step=np.ones(len(esc), dtype=int))
    assert _is_png(d)
    with pytest.raises(PeJaxError, match="trajectories 0"):
        plot_threat_times(tr, dt, tmp_path / "x.png", trajectory=99)


def test_load_traces_from_the_simulate_table(zz, tmp_path):
    from pe_jax_cli.run_commands import _trace_rows, _write_table
    from sims.figures import load_escape_steps, load_traces, plot_threat_times

    spec, tr, res = zz["spec"], zz["traces"], zz["results"]
    spec2 = type(spec)(**{**spec.__dict__, "trace_stride": 1})
    _write_table(tmp_path / "traces.parquet", _trace_rows(tr, spec2))
    _write_table(tmp_path / "trajectories.parquet", res)
    _write_table(tmp_path / "traces.csv", _trace_rows(tr, spec2))
    for name in ("traces.parquet", "traces.csv"):
        got = load_traces(tmp_path / name)
        for c in ("E_x", "P_y", "threat", "t_e", "t_pe"):
            np.testing.assert_allclose(got[c], tr[c])
        steps = tr["step"][0] if "step" in tr else np.arange(1, spec.steps + 1)  # the run's traced steps
        np.testing.assert_allclose(got["time"][0], spec.dt * steps)
    esc = load_escape_steps(tmp_path / "trajectories.parquet")
    np.testing.assert_array_equal(esc, res["escape_step"])
    assert _is_png(plot_threat_times(got, 1.0, tmp_path / "loaded.png", escape_step=esc))
    with pytest.raises(PeJaxError, match="no traces file"):
        load_traces(tmp_path / "missing.parquet")


def test_draw_snapshots_writes_png(zz, tmp_path):
    from sims.figures import draw_snapshots

    out = draw_snapshots(zz["geom"], zz["tensors"], zz["spec"], zz["E"], zz["P"], [0, 20, 60],
                         tmp_path / "snap.png", results=zz["results"], grid=100)
    assert _is_png(out)
    with pytest.raises(PeJaxError, match="outside the run"):
        draw_snapshots(zz["geom"], zz["tensors"], zz["spec"], zz["E"], zz["P"], [61], tmp_path / "bad.png")


def test_animate_writes_gif(zz, tmp_path, monkeypatch):
    from sims.figures import animate

    out = animate(zz["geom"], zz["tensors"], zz["spec"], zz["E"], zz["P"], tmp_path / "run.gif", every=20,
                  grid=60, results=zz["results"])
    data = out.read_bytes()
    assert data[:6] in (b"GIF89a", b"GIF87a") and len(data) > 1000
    assert int.from_bytes(data[6:8], "little") >= 800  # the logical screen width: readable on a screen
    monkeypatch.setitem(sys.modules, "PIL", None)  # as if Pillow were not installed
    with pytest.raises(PeJaxError, match="pillow"):
        animate(zz["geom"], zz["tensors"], zz["spec"], zz["E"], zz["P"], tmp_path / "no.gif")


def test_figure_names_carry_the_trajectory():
    from sims.figures import GIF_MIN_WIDTH, figure_name, gif_width

    assert figure_name("threat_times") == "threat_times.png"
    assert figure_name("snapshots", 3) == "snapshots-t3.png"
    assert figure_name("animation", np.int64(0), ".gif") == "animation-t0.gif"
    assert figure_name("trajectories", [3, 17, 250], ".geojson") == "trajectories-t3-17-250.geojson"
    assert gif_width(1.0) == gif_width(0.5) == GIF_MIN_WIDTH == 800 and gif_width(6.0) == 1600
