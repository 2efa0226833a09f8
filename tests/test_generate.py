"""The map generators (sims/maps/generate.py): exact reflex counts, valid maps and the geometry's
invariants on what they make (not hard-coded region counts), determinism, and ``pe-jax generate``."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from test_properties import check_graphs, check_partition

from pe_jax_cli import main
from precompute.build import build_geometry
from precompute.errors import MapError
from precompute.geometry import reflex_vertices
from precompute.mapio import load_map, parse_map
from sims.maps import bundled_maps, resolve_map
from sims.maps.generate import generate

#: (kind, reflex, seed): one wing, offices with an L-shape and a pillar, two wings, galleries
CASES = [("office", 16, 0), ("office", 23, 3), ("office", 44, 1), ("office", 70, 2), ("gallery", 9, 0), ("gallery", 14, 5)]


@pytest.mark.parametrize("kind,reflex,seed", [c for c in CASES] + [("office", 128, 0), ("office", 256, 1), ("office", 512, 0)])
def test_the_reflex_count_is_exactly_the_target(kind, reflex, seed):
    m = generate(kind, reflex, seed)
    spec = parse_map(m.geojson())
    assert spec.warnings == ()
    assert len(reflex_vertices(spec)) == reflex
    assert shapely.is_valid(spec.polygon)
    plan = m.plan
    if kind == "office":  # the plan adds up: 2 a wing, 4 a door or pillar, 1 an L-shape
        assert 2 * plan["wings"] + 4 * plan["offices"] + 4 * plan["pillars"] + plan["l_shaped_offices"] == reflex


@pytest.mark.parametrize("kind,reflex,seed", CASES)
def test_generated_maps_satisfy_the_geometry_invariants(kind, reflex, seed):
    geom = build_geometry(parse_map(generate(kind, reflex, seed).geojson()))
    check_partition(geom)  # convex regions, areas sum to W, no overlaps
    check_graphs(geom, np.random.default_rng(seed))  # AG ⊆ MVG, MVG symmetric, MVG against sampled hulls
    sc = geom.spec.scenario("default")  # the default scenario is a game: surveillance at t = 0
    assert geom.surveillance_holds(np.array(sc.evader), np.array(sc.pursuer))


def test_the_same_seed_gives_the_same_file_and_another_seed_another():
    assert generate("office", 40, 7).geojson() == generate("office", 40, 7).geojson()
    assert generate("office", 40, 7).geojson() != generate("office", 40, 8).geojson()


def test_bundled_generated_maps_are_what_the_generator_writes():
    for name, (kind, reflex, seed) in {"office128": ("office", 128, 0), "office256": ("office", 256, 0)}.items():
        assert name in bundled_maps()
        assert resolve_map(name).sha256 == parse_map(generate(kind, reflex, seed).geojson()).sha256


def test_bad_requests_are_one_error():
    with pytest.raises(MapError, match="at least 6 reflex vertices"):
        generate("office", 5)
    with pytest.raises(MapError, match="unknown map kind"):
        generate("castle", 20)


def test_generate_command_writes_a_map_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "floor.geojson"
    assert main(["generate", "office", "--reflex", "30", "--seed", "4", "-o", str(out)]) == 0
    spec = load_map(out)
    assert spec.name == "floor" and len(reflex_vertices(spec)) == 30
    before = out.read_bytes()
    assert main(["generate", "office", "--reflex", "31", "-o", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert out.read_bytes() == before
    assert main(["generate", "gallery", "--reflex", "10", "-o", str(out), "--force"]) == 0
    assert len(reflex_vertices(load_map(out))) == 10


# the group prune decides pairs on the third map only (6 pairs of its 14 groups)
@pytest.mark.parametrize("kind,reflex,seed,grouped", [("office", 23, 3, False), ("gallery", 9, 0, False),
                                                      ("office", 16, 0, True)])
def test_the_pruned_numpy_mvg_equals_shapely_hulls_on_every_pair(kind, reflex, seed, grouped, monkeypatch):
    """The MVG's NumPy hulls (edges + bridges), centroid pruning and group pruning decide every pair
    as the clip on shapely's convex hulls does (the MVG before issue 14)."""
    from precompute import graphs
    from precompute.geometry import boundary_edges
    from precompute.graphs import hulls_entered_by_edges

    groups = []
    real = graphs._groups_blocked
    monkeypatch.setattr(graphs, "_groups_blocked", lambda *a: groups.append(real(*a)) or groups[-1])
    geom = build_geometry(parse_map(generate(kind, reflex, seed).geojson()))
    n = geom.num_regions
    ii, jj = np.triu_indices(n, k=1)
    hulls = np.array([geom.regions[i].union(geom.regions[j]).convex_hull for i, j in zip(ii, jj)], dtype=object)
    blocked = hulls_entered_by_edges(hulls, boundary_edges(geom.spec), geom.spec.tol.length)
    assert (geom.mvg_mat[ii, jj] == ~blocked).all()
    assert 0 < (~blocked).sum() < len(ii)  # both kinds of pair occur
    group, groups_blocked = groups[0]
    assert groups_blocked[group[ii], group[jj]].any() == grouped
