"""sims.draw writes readable PNGs of a map's geometry; ``pe-jax draw`` never overwrites silently."""

from __future__ import annotations

import pytest
import shapely
from matplotlib.figure import Figure

from pe_jax_cli import EXIT_USER_ERROR, main
from precompute.errors import PeJaxError
from sims.draw import draw_map, figure_size, label_points, plot_map

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _is_png(path) -> bool:
    data = path.read_bytes()
    return len(data) > 1000 and data[:8] == PNG_MAGIC


@pytest.mark.parametrize("name", ["l_shape", "spike"])
@pytest.mark.parametrize("options", [{}, {"mvg_of": 0, "rvg": True, "labels": True}])
def test_draw_map_writes_png(tmp_path, name, options, geometry):
    geom = geometry(name)
    out = draw_map(geom, tmp_path / "sub" / f"{name}.png", **options)
    assert out == tmp_path / "sub" / f"{name}.png"
    assert _is_png(out)


def test_draw_map_every_region_of_spike(tmp_path, geometry):
    geom = geometry("spike")
    for k in range(geom.num_regions):
        assert _is_png(draw_map(geom, tmp_path / f"mvg{k}.png", mvg_of=k, rvg=True, labels=True))


def test_draw_map_onto_given_axes(tmp_path, geometry):
    geom = geometry("l_shape")
    fig = Figure(figsize=(4, 4))  # no canvas attached: savefig finds one for PNG
    ax = fig.add_subplot()
    out = draw_map(geom, tmp_path / "l.png", labels=True, ax=ax)
    assert _is_png(out)
    assert ax.get_title().startswith("l_shape")


def test_plot_map_rejects_unknown_region(geometry):
    geom = geometry("l_shape")
    fig = Figure()
    with pytest.raises(PeJaxError, match="regions 0..2"):
        plot_map(fig.add_subplot(), geom, mvg_of=geom.num_regions)


def test_label_points_inside_their_regions(geometry):
    geom = geometry("zigzag4")
    xy, radius = label_points(geom)
    assert xy.shape == (geom.num_regions, 2) and (radius > 0).all()
    for (x, y), r in zip(xy, geom.regions):
        assert r.buffer(1e-9).contains(shapely.Point(x, y))


def test_figure_size_follows_aspect_ratio(geometry):
    w, h = figure_size(geometry("spike"))  # 14 x 10
    assert 1.2 < w / h < 1.6
    w, h = figure_size(geometry("comb"))  # 59 x 6
    assert w / h > 8 and w <= 36.0


def test_cli_draw_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "spike.png"
    out.write_bytes(b"keep me")
    rc = main(["draw", "spike", "-o", str(out)])
    assert rc == EXIT_USER_ERROR == 2
    err = capsys.readouterr().err
    assert "--force" in err and str(out) in err
    assert out.read_bytes() == b"keep me"


def test_cli_draw_force_overwrites(tmp_path, capsys):
    out = tmp_path / "spike.png"
    out.write_bytes(b"old")
    assert main(["draw", "spike", "-o", str(out), "--force", "--labels", "--rvg", "--mvg-of", "2"]) == 0
    assert _is_png(out)
    assert "wrote" in capsys.readouterr().err


# ----------------------------------------------------------------------------------------------
# Ω-borders and the refinement of one path


def test_plot_map_hands_its_legend_entries_to_overlays(geometry):
    from sims.draw import add_legend

    geom = geometry("spike")
    fig = Figure()
    ax = fig.add_subplot()
    handles = ["sentinel"]
    plot_map(ax, geom, legend=False, handles=handles)
    assert handles[0] == "sentinel" and len(handles) > 3 and ax.get_legend() is None
    labels = [h.get_label() for h in handles[1:]]
    assert any(t.startswith("reflex vertices") for t in labels)
    leg = add_legend(ax, handles[1:])
    assert [t.get_text() for t in leg.get_texts()] == labels


@pytest.mark.parametrize("ratio, empty", [(1.5, 0), (0.9, 2)])
def test_plot_omega_returns_handles_and_marks_empty_borders(ratio, empty, geometry):
    from precompute.omega import compute_omega
    from sims.draw import plot_omega

    geom = geometry("spike")
    res = compute_omega(geom, ratio, "fixedpoint")
    assert len(res.empty_states()) == empty
    fig = Figure()
    ax = fig.add_subplot()
    plot_map(ax, geom, legend=False)
    labels = [h.get_label() for h in plot_omega(ax, res)]
    assert labels[0].startswith("Ω-border")
    assert any("empty Ω-border" in t for t in labels) == bool(empty)
    crosses = [ln for ln in ax.lines if ln.get_marker() == "x"]
    assert len(crosses) == empty


@pytest.mark.parametrize("name, vp, method", [("spike", "1.5", "thesis"), ("spike", "1.5", "fixedpoint"),
                                              ("zigzag4", "1", "fixedpoint")])
def test_cli_draw_omega_writes_png(tmp_path, capsys, name, vp, method):
    out = tmp_path / f"{name}_omega.png"
    assert main(["draw", name, "-o", str(out), "--omega", "--vp", vp, "--ve", "1", "--method", method]) == 0
    assert _is_png(out)
    err = capsys.readouterr().err
    assert "0 of" in err and "Ω-borders empty" in err and "wrote" in err


def test_cli_draw_omega_with_empty_borders(tmp_path, capsys):
    out = tmp_path / "p5.png"
    assert main(["draw", "pillar5", "-o", str(out), "--omega", "--vp", "0.9", "--ve", "1"]) == 0
    assert _is_png(out)
    assert "10 of 10 Ω-borders empty" in capsys.readouterr().err


def test_parse_path_follows_the_taut_legs(geometry):
    from precompute.omega import DIR_INDEX
    from sims.draw import parse_path

    geom = geometry("spike")
    assert geom.reflex[1].xy.tolist() == [-1.0, 4.0] and geom.reflex[0].xy.tolist() == [1.0, 4.0]
    p = parse_path(geom, "1,0")  # leg 1→0 leaves 1 ccw and arrives at 0 ccw
    assert p.states == ((1, DIR_INDEX["ccw"]), (0, DIR_INDEX["ccw"])) and not p.cycle
    c = parse_path(geometry("pillar5"), "0,4,3,2,1,0")
    assert c.cycle and [v for v, _ in c.states] == [0, 4, 3, 2, 1]
    assert {d for _, d in c.states} == {DIR_INDEX["ccw"]}


def test_cli_draw_steps_writes_png(tmp_path, capsys):
    out = tmp_path / "steps.png"
    assert main(["draw", "spike", "-o", str(out), "--steps", "1,0", "--vp", "1.5", "--ve", "1"]) == 0
    assert _is_png(out)
    assert "1(ccw) → 0(ccw)" in capsys.readouterr().err


@pytest.mark.parametrize("name, path", [("zigzag4", "3,0,2,1"), ("pillar5", "0,4,3,2,1,0")])
def test_draw_steps_two_panels_and_cycles(tmp_path, name, path, geometry):
    from precompute.omega import leg_distances
    from sims.draw import draw_steps, parse_path

    geom = geometry(name)
    out = draw_steps(geom, parse_path(geom, path), leg_distances(geom), 1.0, tmp_path / "s.png")
    assert _is_png(out)


def test_refinement_panels_match_refine_path(geometry):
    import numpy as np

    from precompute.omega import REACH_TOL, leg_distances
    from sims.draw import parse_path, refinement_panels

    geom = geometry("zigzag4")
    legs = leg_distances(geom)
    tol = REACH_TOL * geom.spec.tol.scale
    path = parse_path(geom, "3,0,2")
    steps, ref = refinement_panels(path, legs, 1.0, tol)
    assert len(steps) == 4  # two forward steps, two backward steps
    assert all(np.array_equal(a, b) for a, b in zip(steps[1].masks, ref.forward))
    assert all(np.array_equal(a, b) for a, b in zip(steps[-1].masks, ref.final))
    two, _ = refinement_panels(path, legs, 1.0, tol, per_step=False)
    assert len(two) == 2 and len(two[0].reach) == len(two[1].reach) == 2
    # forward step i cuts Ω_{i+1} only
    assert np.array_equal(steps[0].masks[2], np.ones_like(ref.forward[2]))


def test_reach_field_agrees_with_sample_distances(geometry):
    import numpy as np

    from precompute.omega import compute_omega
    from sims.draw import _mask_runs, _reach_grid, reach_field

    geom = geometry("spike")
    res = compute_omega(geom, 1.5, "fixedpoint")
    state = (1, 0)
    xy = res.samples(state)
    mask = res.masks[state]
    radius = 3.0
    X, Y, inside = _reach_grid(geom, n=60)
    F = reach_field(geom, _mask_runs(mask, xy), radius, X, Y, inside)
    pts = np.column_stack([X[inside], Y[inside]])
    exact = geom.geodesic.distances(pts, xy[mask]).min(axis=1)
    near = exact <= radius + res.legs.spacing
    assert near.sum() > 50
    # the runs are segments: never farther than the samples, at most half a spacing closer
    assert (F[inside][near] <= exact[near] + 1e-9).all()
    assert (F[inside][near] >= exact[near] - 0.5 * res.legs.spacing - 1e-9).all()
    assert (F[inside][~near] > radius).all()


@pytest.mark.parametrize("path, message", [
    ("0,0", "vertex 0 follows itself"),
    ("0,7", "7 is not a reflex vertex of 'spike' (it has 0..1"),
    ("1,0,1", "does not round vertex 0 in one direction"),
    ("1", "at least two reflex vertices"),
    ("a,b", "reflex vertex indices separated by commas"),
])
def test_cli_draw_steps_rejects_bad_paths(tmp_path, capsys, path, message):
    out = tmp_path / "bad.png"
    rc = main(["draw", "spike", "-o", str(out), "--steps", path, "--vp", "1.5", "--ve", "1"])
    assert rc == EXIT_USER_ERROR == 2
    err = capsys.readouterr().err
    assert "pe-jax: error: " in err and message in err and "Traceback" not in err
    assert not out.exists()


def test_cli_draw_steps_rejects_missing_rvg_edge(tmp_path, capsys):
    rc = main(["draw", "zigzag4", "-o", str(tmp_path / "x.png"), "--steps", "0,1", "--vp", "1", "--ve", "1"])
    assert rc == 2
    assert "0 and 1 are not joined by an RVG edge (RVG neighbours of 0: 2, 3)" in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["--omega"], "--omega needs the speeds: add --vp and --ve"),
    (["--omega", "--vp", "1"], "add --ve"),
    (["--steps", "1,0", "--ve", "1"], "--steps needs the speeds: add --vp"),
    (["--vp", "1", "--ve", "1"], "only apply with --omega or --steps"),
    (["--steps", "1,0", "--vp", "1", "--ve", "1", "--method", "thesis"], "--method and --paths apply to --omega"),
    (["--omega", "--vp", "1", "--ve", "1", "--mvg-of", "0"], "--mvg-of cannot be combined with --omega"),
])
def test_cli_draw_overlay_options_are_checked(tmp_path, capsys, argv, message):
    out = tmp_path / "x.png"
    assert main(["draw", "spike", "-o", str(out), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()


def test_cli_draw_refuses_a_zero_speed(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["draw", "spike", "-o", str(tmp_path / "x.png"), "--omega", "--vp", "1", "--ve", "0"])
    assert e.value.code == 2
    assert "argument --ve: '0' is not a positive number" in capsys.readouterr().err


def test_cli_draw_omega_and_steps_exclusive(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["draw", "spike", "-o", str(tmp_path / "x.png"), "--omega", "--steps", "1,0", "--vp", "1", "--ve", "1"])
    assert e.value.code == 2
    assert "not allowed with argument" in capsys.readouterr().err
