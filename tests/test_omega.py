"""Ω-borders: the spike by hand, the L-shape, pillar5's cycle, fixed point ⊆ per path, convergence."""

import math

import numpy as np
import pytest

from precompute import omega as O
from precompute.errors import PeJaxError

CCW, CW = 0, 1


def vertex(g, xy):
    return next(v.index for v in g.reflex if np.allclose(v.xy, xy))


def border_ends(res, state):
    (seg,) = res.segments(state)
    return seg


def test_spike_by_hand_at_ratio_1_5(geometry):
    g = geometry("spike")
    a, b = vertex(g, (-1, 4)), vertex(g, (1, 4))
    h = 0.01
    legs = O.leg_distances(g, spacing=h)
    ref = O.refine_path(O.EscapePath(((a, CCW), (b, CCW))), legs, 1.5, 1e-8)
    # Ω(a, ccw): the horizontal ray at a, cut at distance d(a, b)·1.5 − d(a, b) = 1 from a
    xy_a = legs.samples[O.state_ray_index((a, CCW))][ref.final[0]]
    np.testing.assert_allclose(xy_a[[0, -1]], [[-1, 4], [-2, 4]], atol=1e-9)
    # forward-refined border at b: from b along (1, −1)/√2 to (1 + u, 4 − u), u = √3.5 − 1
    u = math.sqrt(3.5) - 1
    xy_b = legs.samples[O.state_ray_index((b, CCW))][ref.forward[1]]
    np.testing.assert_allclose(xy_b[0], [1, 4], atol=1e-9)
    assert np.linalg.norm(xy_b[-1] - [1 + u, 4 - u]) <= h
    res = O.compute_omega(g, 1.5, "thesis", "tree", spacing=h)
    np.testing.assert_allclose(border_ends(res, (a, CCW)), [[-1, 4], [-2, 4]], atol=1e-9)


def test_spike_borders_shrink_to_the_vertices_at_equal_speeds(geometry):
    g = geometry("spike")
    a, b = vertex(g, (-1, 4)), vertex(g, (1, 4))
    legs = O.leg_distances(g, spacing=0.01)
    ref = O.refine_path(O.EscapePath(((a, CCW), (b, CCW))), legs, 1.0, O.REACH_TOL * g.spec.tol.scale)
    for mask, st, xy in ((ref.final[0], (a, CCW), (-1, 4)), (ref.final[1], (b, CCW), (1, 4))):
        kept = legs.samples[O.state_ray_index(st)][mask]
        np.testing.assert_allclose(kept, [xy])
    for method in ("thesis", "fixedpoint"):
        res = O.compute_omega(g, 1.0, method, legs=legs)
        np.testing.assert_allclose(border_ends(res, (a, CCW)), [[-1, 4], [-1, 4]])
        assert not res.empty_states()


def test_l_shape_has_only_single_vertex_paths_and_full_rays(geometry):
    g = geometry("l_shape")
    paths = O.enumerate_paths(g, "tree")
    assert O.path_counts(paths) == {"total": 2, "single_vertex": 2, "sequences": 0, "cycles": 0, "longest": 1}
    for ratio in (0.1, 1.0, 3.0):
        for method in ("thesis", "fixedpoint"):
            res = O.compute_omega(g, ratio, method)
            assert all(m.all() for m in res.masks.values())


def test_pillar5_cycle_fixed_point_empties_when_the_evader_is_faster(geometry):
    g = geometry("pillar5")
    legs = O.leg_distances(g)
    slow = O.compute_omega(g, 0.8, "fixedpoint", legs=legs)
    assert len(slow.empty_states()) == 2 * g.num_reflex
    fast = O.compute_omega(g, 2.0, "fixedpoint", legs=legs)
    assert fast.empty_states() == []
    assert fast.iterations >= 1 and not fast.cap_hit


def test_pillar5_per_path_cycles_terminate_and_report_iterations(geometry):
    g = geometry("pillar5")
    with pytest.raises(PeJaxError, match="tree"):
        O.enumerate_paths(g, "tree")
    paths = O.enumerate_paths(g, "simple:5")
    counts = O.path_counts(paths)
    assert counts["cycles"] == 10  # the 5-cycle, from each vertex, both ways round
    for ratio in (0.8, 1.0, 1.3):
        res = O.compute_omega(g, ratio, "thesis", "simple:5", paths=paths)
        assert res.paths["cycle_iterations_max"] >= 1
        assert not res.cap_hit
    assert O.compute_omega(g, 0.8, "thesis", "simple:5", paths=paths).empty_states()


@pytest.mark.parametrize("name", ["zigzag4", "office58_tree"])
@pytest.mark.parametrize("ratio", [1.0, 1.3])
def test_fixed_point_is_inside_the_per_path_result(name, ratio, geometry):
    g = geometry(name)
    legs = O.leg_distances(g)
    fp = O.compute_omega(g, ratio, "fixedpoint", legs=legs)
    th = O.compute_omega(g, ratio, "thesis", "tree", legs=legs)
    for s in fp.masks:
        assert not (fp.masks[s] & ~th.masks[s]).any(), s
    rows = O.compare_borders(fp, th)
    assert all(r["only_in_inner"] == 0 for r in rows)


@pytest.mark.parametrize("name", ["spike", "zigzag4", "pillar5"])
def test_halving_the_spacing_moves_border_ends_by_less_than_the_spacing(name, geometry):
    g = geometry(name)
    h = O.default_spacing(g) * 2
    coarse = O.compute_omega(g, 1.3, "fixedpoint", spacing=h)
    fine = O.compute_omega(g, 1.3, "fixedpoint", spacing=h / 2)
    for s in coarse.masks:
        c, f = coarse.segments(s), fine.segments(s)
        assert len(c) == len(f), s
        for sc, sf in zip(c, f):
            assert np.linalg.norm(sc - sf, axis=1).max() <= h + 1e-9, (s, sc, sf)


@pytest.mark.parametrize("name", ["spike", "zigzag4", "pillar5_with_corners", "office58_tree"])
def test_critical_ratio_is_monotone(name, geometry):
    g = geometry(name)
    c = O.critical_ratio(g, "fixedpoint", resolution=1e-2)
    legs = O.leg_distances(g)
    assert c.ratio is not None and c.collapsing
    for r in (c.ratio, c.ratio * 1.1, c.ratio * 2):
        assert O.compute_omega(g, r, "fixedpoint", legs=legs).empty_states() == []
    for r in (c.below, c.below * 0.9):
        assert O.compute_omega(g, r, "fixedpoint", legs=legs).empty_states()


def test_path_explosion_is_refused_with_a_clear_error(geometry):
    g = geometry("comb")
    with pytest.raises(O.PathExplosion, match="cap of 1,000 paths"):
        O.enumerate_paths(g, "simple:10", cap=1000)


def test_bad_modes_are_refused(geometry):
    g = geometry("spike")
    for mode in ("simple:0", "simple:x", "all"):
        with pytest.raises(PeJaxError):
            O.enumerate_paths(g, mode)
    with pytest.raises(PeJaxError):
        O.compute_omega(g, 1.0, "magic")
    with pytest.raises(PeJaxError):
        O.leg_distances(g, spacing=0)


def test_omega_cli_json_and_compare(capsys):
    import json

    from pe_jax_cli import main

    assert main(["omega", "spike", "--vp", "1.5", "--ve", "1", "--json", "--compare", "--spacing", "0.01"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"borders", "paths", "iterations", "timings", "comparison"} <= set(out)
    by_state = {(b["vertex"], b["direction"]): b for b in out["borders"]}
    a = next(b for b in out["borders"] if b["vertex_xy"] == [-1.0, 4.0] and b["direction"] == "ccw")
    assert a["segments"] == [[[-1.0, 4.0], [-2.0, 4.0]]] and not a["empty"]
    assert len(by_state) == 4
    assert all(r["only_in_inner"] == 0 for r in out["comparison"]["states"])
    assert main(["critical-ratio", "pillar5", "--json", "--resolution", "0.01"]) == 0
    c = json.loads(capsys.readouterr().out)
    assert abs(c["critical_ratio"] - 1.0) <= 0.01 and c["collapsing_below"]
    assert main(["omega", "office58", "--vp", "1", "--ve", "1", "--method", "thesis"]) == 2
    assert "tree RVG" in capsys.readouterr().err


def test_default_spacing_is_rotation_invariant(geometry, tmp_path):
    """Issue 13: the bounding box gave a rotated map other samples per ray (13 instead of 15). The
    default spacing comes from the minimum-area rectangle: zigzag4 rotated by 37°, scaled by 3.7 and
    moved to (1000, −500) gets the same number of samples on every ray."""
    import json

    from shapely import affinity

    from precompute.build import build_geometry
    from sims.maps import bundled_map_path, resolve_map

    g = geometry("zigzag4")
    data = json.loads(bundled_map_path("zigzag4").read_text())
    feat = data["features"][0] if data.get("type") == "FeatureCollection" else data
    poly = affinity.translate(affinity.scale(affinity.rotate(resolve_map("zigzag4").polygon, 37, origin=(0, 0)),
                                             3.7, 3.7, origin=(0, 0)), 1000, -500)
    feat["geometry"] = {"type": "Polygon", "coordinates": [list(map(list, poly.exterior.coords))]
                        + [list(map(list, r.coords)) for r in poly.interiors]}
    feat.setdefault("properties", {}).pop("scenarios", None)
    feat["properties"].pop("forbidden_rvg_edges", None)
    path = tmp_path / "moved.geojson"
    path.write_text(json.dumps(feat))
    moved = build_geometry(resolve_map(str(path)))
    assert O.default_spacing(moved) == pytest.approx(3.7 * O.default_spacing(g), rel=1e-9)
    counts = sorted(len(s) for s in O.leg_distances(g).samples)
    assert sorted(len(s) for s in O.leg_distances(moved).samples) == counts
