"""Every bundled map agrees with the counts an independent implementation of definitions §2 found."""

import json

import networkx as nx
import numpy as np
import pytest

from helpers import FIXTURES
from pe_jax_cli import main


@pytest.mark.parametrize("name", FIXTURES)
def test_counts_match_expected(name, geometry, expected):
    g, exp = geometry(name), expected(name)
    c = exp["counts"]
    s = g.summary()
    assert s["reflex_vertices"] == c["reflex_vertices"]
    assert s["inflection_rays"] == c["inflection_rays"]
    assert s["bitangents"] == c["bitangents"]
    assert s["bitangents_polygon_edges"] == exp["bitangents"]["polygon_edges"]
    assert s["regions"] == c["regions"]
    assert s["mvg_edges"] == c["mvg_edges"]
    assert s["ag_edges"] == c["ag_edges"]
    assert s["rvg_edges_before_forbidden"] == c["rvg_edges"]
    assert s["rvg_edges"] == c.get("rvg_edges_after_forbidden", c["rvg_edges"])
    assert s["area"] == pytest.approx(exp["area"], rel=1e-9)
    assert nx.is_tree(g.rvg_full) == exp["rvg_is_tree"]
    if "rvg_after_forbidden" in exp:
        assert nx.is_tree(g.rvg) == exp["rvg_after_forbidden"]["is_tree"]


@pytest.mark.parametrize("name", FIXTURES)
def test_reflex_vertices_and_rays_match_expected(name, geometry, expected):
    g, exp = geometry(name), expected(name)
    ours = {tuple(np.round(v.xy, 6)) for v in g.reflex}
    theirs = {tuple(np.round(p, 6)) for p in exp["reflex_vertices"]}
    assert ours == theirs
    ours_rays = {(tuple(np.round(r.start, 6)), tuple(np.round(r.end, 6)), r.which) for r in g.rays}
    theirs_rays = {(tuple(np.round(r["from"], 6)), tuple(np.round(r["to"], 6)), r["rho"]) for r in exp["inflection_rays"]}
    assert ours_rays == theirs_rays


@pytest.mark.parametrize("name", FIXTURES)
def test_partition_covers_the_map(name, geometry):
    g = geometry(name)
    areas = np.array([r.area for r in g.regions])
    assert areas.sum() == pytest.approx(g.spec.polygon.area, rel=1e-9)
    for r in g.regions:
        assert r.convex_hull.area - r.area <= 1e-9 * r.area


@pytest.mark.parametrize("name", ["l_shape", "spike", "zigzag4", "office58_tree"])
def test_info_json_schema(name, capsys, expected):
    assert main(["info", name, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    exp = expected(name)
    assert len(out["reflex_vertices"]) == exp["counts"]["reflex_vertices"]
    assert len(out["inflection_rays"]) == 2 * len(out["reflex_vertices"])
    assert len(out["bitangents"]) == exp["counts"]["bitangents"]
    assert len(out["regions"]) == exp["counts"]["regions"]
    assert len(out["ag_edges"]) == exp["counts"]["ag_edges"]
    assert len(out["mvg_edges"]) == exp["counts"]["mvg_edges"]
    assert len(out["rvg_edges"]) == exp["counts"].get("rvg_edges_after_forbidden", exp["counts"]["rvg_edges"])
    assert all(i < j for i, j in out["bitangents"] + out["rvg_edges"] + out["mvg_edges"] + out["ag_edges"])
    for ring in out["regions"]:
        xy = np.array(ring)
        signed = 0.5 * np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1])
        assert signed > 0  # ccw
    assert out["area"] == pytest.approx(exp["area"], rel=1e-9)
    assert {"partition", "MVG", "total"} <= set(out["timings"])
    # rays come as ρ_a then ρ_b for each reflex vertex
    for k, v in enumerate(out["reflex_vertices"]):
        assert out["inflection_rays"][2 * k][0] == v and out["inflection_rays"][2 * k + 1][0] == v


@pytest.mark.parametrize("name", FIXTURES)
def test_scenario_distances_match_expected(name, geometry, expected):
    g, exp = geometry(name), expected(name)
    for chk in exp["scenario_checks"]:
        sc = g.spec.scenario(chk["name"])
        assert g.geodesic.distance(sc.evader, sc.pursuer) == pytest.approx(chk["d_evader_pursuer"], abs=1e-8)
        # expected lists follow their reflex order; match by coordinates
        their_xy = [tuple(np.round(p, 6)) for p in exp["reflex_vertices"]]
        ours = {tuple(np.round(v.xy, 6)): v.index for v in g.reflex}
        d_e = g.geodesic.to_reflex(np.array([sc.evader]))[0]
        d_p = g.geodesic.to_reflex(np.array([sc.pursuer]))[0]
        for k, xy in enumerate(their_xy):
            assert d_e[ours[xy]] == pytest.approx(chk["d_evader_reflex"][k], abs=1e-8)
            assert d_p[ours[xy]] == pytest.approx(chk["d_pursuer_reflex"][k], abs=1e-8)
        if "d_pursuer_inflection_rays" not in chk:
            continue
        rays = exp["inflection_rays"]
        a = np.array([r["from"] for r in rays])
        b = np.array([r["to"] for r in rays])
        dp, _ = g.geodesic.to_segments(np.array([sc.pursuer]), a, b)
        de, _ = g.geodesic.to_segments(np.array([sc.evader]), a, b)
        np.testing.assert_allclose(dp[0], chk["d_pursuer_inflection_rays"], atol=1e-8)
        np.testing.assert_allclose(de[0], chk["d_evader_inflection_rays"], atol=1e-8)
