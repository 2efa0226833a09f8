"""Malformed maps through the command line: exit status 2, one ``pe-jax: error:`` line, no traceback.

Each case writes a map file to ``tmp_path`` and runs ``pe_jax_cli.main(["info", path])``. Fixable
defects (duplicate or collinear vertices, a clockwise exterior) load with a warning and give the same
geometry as the clean map.
"""

from __future__ import annotations

import json

import pytest

from pe_jax_cli import main
from sims.maps import bundled_map_path

L_RING = [[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2], [0, 0]]  # [0,2]² minus [1,2]², reflex (1,1)
SQUARE = [[0, 0], [4, 0], [4, 4], [0, 4], [0, 0]]
HOLE_A = [[1, 1], [1, 2], [2, 2], [2, 1], [1, 1]]  # clockwise


def feature(rings, properties=None, gtype="Polygon") -> str:
    return json.dumps(
        {"type": "Feature", "properties": properties or {}, "geometry": {"type": gtype, "coordinates": rings}}
    )


def scenario(**kw) -> dict:
    s = {"name": "s", "evader": [0.5, 1.5], "pursuer": [0.5, 0.5], "ve": 1.0, "vp": 1.0}
    s.update(kw)
    return s


def bundled_with(name: str, **props) -> str:
    """A bundled map's GeoJSON text with extra properties."""
    obj = json.loads(bundled_map_path(name).read_text())
    obj["features"][0]["properties"].update(props)
    return json.dumps(obj)


def run_cli(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as e:  # argparse
        code = e.code
    except Exception as e:  # noqa: BLE001 - an uncaught exception is the failure being tested for
        out, err = capsys.readouterr()
        pytest.fail(f"uncaught {type(e).__name__}: {e} (stderr: {err!r})")
    out, err = capsys.readouterr()
    return code, out, err


def run_info(tmp_path, capsys, text: str, filename: str = "map.geojson", *extra: str):
    path = tmp_path / filename
    path.write_text(text, encoding="utf-8")
    return run_cli(["info", str(path), *extra], capsys)


def error_line(code, out, err) -> str:
    """Check a user error (status 2, one error line, no traceback) and return the line."""
    assert "Traceback" not in out and "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, f"exit status {code}, stderr {err!r}"
    assert len(lines) == 1, f"stderr is not one line: {err!r}"
    assert lines[0].startswith("pe-jax: error:"), lines[0]
    return lines[0]


def assert_names(line: str, *needles: str) -> None:
    for n in needles:
        assert n.lower() in line.lower(), f"{n!r} not in {line!r}"


def summary_of(tmp_path, capsys, text: str, filename: str) -> dict:
    code, out, err = run_info(tmp_path, capsys, text, filename, "--json")
    assert code == 0, err
    s = json.loads(out)["summary"]
    s.pop("name")
    return s


# ----------------------------------------------------------------------------------------------
# malformed rings and holes

CASES = {
    # id: (GeoJSON text, words the message must contain)
    "bowtie": (feature([[[0, 0], [2, 2], [2, 0], [0, 3], [0, 0]]]), ["exterior ring", "self-intersects", "(1.2, 1.2)"]),
    "touches-itself-at-vertex": (
        feature([[[0, 0], [1, 0], [1, 1], [2, 1], [2, 2], [1, 2], [1, 1], [0, 1], [0, 0]]]),
        ["exterior ring", "touches itself"],
    ),
    "vertex-on-own-edge": (
        feature([[[0, 0], [4, 0], [4, 4], [3, 4], [2, 0], [1, 4], [0, 4], [0, 0]]]),
        ["exterior ring", "touches itself"],
    ),
    "hole-outside": (feature([SQUARE, [[5, 5], [5, 6], [6, 6], [6, 5], [5, 5]]]), ["hole 1", "outside"]),
    "hole-crossing": (feature([SQUARE, [[3, 1], [3, 2], [5, 2], [5, 1], [3, 1]]]), ["hole 1", "crosses"]),
    "hole-touches-exterior-at-point": (
        feature([SQUARE, [[0, 2], [1, 3], [1, 1], [0, 2]]]),
        ["hole 1", "touches the exterior"],
    ),
    "hole-touches-exterior-corner": (
        feature([SQUARE, [[0, 0], [1, 2], [2, 1], [0, 0]]]),
        ["hole 1", "touches the exterior"],
    ),
    "holes-touch": (
        feature([SQUARE, HOLE_A, [[2, 2], [2, 3], [3, 3], [3, 2], [2, 2]]]),
        ["holes 1 and 2", "touch"],
    ),
    "holes-overlap": (
        feature([SQUARE, HOLE_A, [[1.5, 1.5], [1.5, 3], [3, 3], [3, 1.5], [1.5, 1.5]]]),
        ["holes 1 and 2", "overlap"],
    ),
    "two-vertices": (feature([[[0, 0], [1, 1], [0, 0]]]), ["exterior ring", "fewer than 3 distinct vertices"]),
    "two-distinct-of-four": (
        feature([[[0, 0], [1, 1], [1, 1], [0, 0], [0, 0]]]),
        ["exterior ring", "fewer than 3 distinct vertices"],
    ),
    "hole-two-vertices": (feature([SQUARE, [[1, 1], [2, 2], [1, 1]]]), ["hole 1", "fewer than 3"]),
    "nan": (
        '{"type": "Feature", "properties": {}, "geometry": {"type": "Polygon",'
        ' "coordinates": [[[0, 0], [1, 0], [NaN, 1], [0, 1], [0, 0]]]}}',
        ["exterior ring", "vertex 2", "non-finite", "nan"],
    ),
    "infinity": (
        '{"type": "Feature", "properties": {}, "geometry": {"type": "Polygon",'
        ' "coordinates": [[[0, 0], [1, 0], [Infinity, 1], [0, 1], [0, 0]]]}}',
        ["exterior ring", "vertex 2", "non-finite", "inf"],
    ),
    "minus-infinity-in-hole": (
        '{"type": "Feature", "properties": {}, "geometry": {"type": "Polygon",'
        ' "coordinates": [[[0, 0], [4, 0], [4, 4], [0, 4]], [[1, 1], [1, -Infinity], [2, 2]]]}}',
        ["hole 1", "vertex 1", "non-finite"],
    ),
    "not-numbers": (feature([[["a", "b"], [1, 0], [1, 1]]]), ["exterior ring", "coordinates"]),
    "ragged": (feature([[[0, 0], [1], [1, 1]]]), ["exterior ring", "coordinates"]),
}


@pytest.mark.parametrize("case", list(CASES))
def test_malformed_ring(case, tmp_path, capsys):
    text, needles = CASES[case]
    line = error_line(*run_info(tmp_path, capsys, text))
    assert_names(line, *needles)


def test_symmetric_bowtie(tmp_path, capsys):
    # the two lobes cancel (signed area 0): once reported as "has zero area"
    line = error_line(*run_info(tmp_path, capsys, feature([[[0, 0], [2, 2], [2, 0], [0, 2], [0, 0]]])))
    assert_names(line, "exterior ring", "self-intersects", "(1, 1)")


COLLINEAR = {
    "diagonal": [[0, 0], [1, 1], [2, 2], [0, 0]],
    "four-on-x-axis": [[0, 0], [1, 0], [2, 0], [3, 0], [0, 0]],
    "flat-triangle": [[0, 0], [1, 0], [0.5, 1e-10], [0, 0]],
}


@pytest.mark.parametrize("case", list(COLLINEAR))
def test_zero_area(case, tmp_path, capsys):
    # once reported as "doubles back on itself ... the ring touches itself"
    line = error_line(*run_info(tmp_path, capsys, feature([COLLINEAR[case]])))
    assert_names(line, "exterior ring", "zero area")


@pytest.mark.parametrize("case", ["touches-itself-at-vertex", "vertex-on-own-edge"])
def test_self_touch_is_located(case, tmp_path, capsys):
    where = {"touches-itself-at-vertex": "(1, 1)", "vertex-on-own-edge": "(2, 0)"}[case]
    line = error_line(*run_info(tmp_path, capsys, CASES[case][0]))
    assert_names(line, "touches itself", where)


@pytest.mark.parametrize("bad", ['"2"', "true"], ids=["string", "boolean"])
def test_ring_coordinates_must_be_numbers(bad, tmp_path, capsys):
    text = feature([[[0, 0], [2, 0], ["X", 1], [0, 1]]]).replace('"X"', bad)
    line = error_line(*run_info(tmp_path, capsys, text))
    assert_names(line, "exterior ring", "coordinates")


# ----------------------------------------------------------------------------------------------
# scenarios and forbidden RVG edges


SCENARIO_CASES = {
    "evader-outside": (scenario(evader=[1.5, 1.5]), ["scenario 's'", "evader", "(1.5, 1.5)", "outside"]),
    "pursuer-outside": (scenario(pursuer=[3, -1]), ["scenario 's'", "pursuer", "(3, -1)", "outside"]),
    "evader-in-the-notch-corner": (scenario(evader=[2, 2]), ["evader", "(2, 2)", "outside"]),
    "ve-zero": (scenario(ve=0), ["scenario 's'", "ve", "positive", "0"]),
    "vp-negative": (scenario(vp=-1.5), ["scenario 's'", "vp", "positive", "-1.5"]),
    "vp-not-a-number": (scenario(vp="fast"), ["vp", "number", "fast"]),
    "evader-not-a-pair": (scenario(evader=[1]), ["evader", "[x, y] pair"]),
    "missing-pursuer": ({"name": "s", "evader": [0.5, 0.5], "ve": 1, "vp": 1}, ["scenario 's'", "pursuer"]),
}


@pytest.mark.parametrize("case", list(SCENARIO_CASES))
def test_bad_scenario(case, tmp_path, capsys):
    sc, needles = SCENARIO_CASES[case]
    line = error_line(*run_info(tmp_path, capsys, feature([L_RING], {"scenarios": [sc]})))
    assert_names(line, *needles)


def test_scenario_nan_speed(tmp_path, capsys):
    text = feature([L_RING], {"scenarios": [scenario()]}).replace('"ve": 1.0', '"ve": NaN')
    line = error_line(*run_info(tmp_path, capsys, text))
    assert_names(line, "ve", "positive")


def test_duplicate_scenario_names(tmp_path, capsys):
    line = error_line(*run_info(tmp_path, capsys, feature([L_RING], {"scenarios": [scenario(), scenario()]})))
    assert_names(line, "scenario names are not unique")


def test_forbidden_edge_to_a_convex_corner(tmp_path, capsys):
    # (1, 1) is the L-shape's reflex vertex, (2, 0) a convex corner
    text = feature([L_RING], {"forbidden_rvg_edges": [[[1, 1], [2, 0]]]})
    line = error_line(*run_info(tmp_path, capsys, text))
    assert_names(line, "forbidden_rvg_edges[0]", "(2, 0)", "not a reflex vertex")


def test_forbidden_edge_at_a_non_vertex_point_of_spike(tmp_path, capsys):
    # spike has two reflex vertices, a=(-1,4) and b=(1,4), joined by a polygon edge (its only RVG
    # edge), so no pair of reflex vertices is a non-edge: use a point in the middle of that edge
    text = bundled_with("spike", forbidden_rvg_edges=[[[-1, 4], [0, 4]]])
    line = error_line(*run_info(tmp_path, capsys, text))
    assert_names(line, "forbidden_rvg_edges[0]", "(0, 4)", "not a reflex vertex")


def test_forbidden_edge_between_reflex_vertices_not_in_rvg(tmp_path, capsys):
    # zigzag4: reflex (11, 10) and (5, 1) are not joined in the RVG (its edges are 0-2, 0-3, 1-2)
    text = bundled_with("zigzag4", forbidden_rvg_edges=[[[11, 10], [5, 1]]])
    line = error_line(*run_info(tmp_path, capsys, text))
    assert_names(line, "forbidden_rvg_edges[0]", "(11, 10)", "(5, 1)", "not an RVG edge")


def test_forbidden_edge_second_entry_is_named(tmp_path, capsys):
    text = bundled_with("zigzag4", forbidden_rvg_edges=[[[6, 5], [10, 6]], [[11, 10], [5, 1]]])
    line = error_line(*run_info(tmp_path, capsys, text))
    assert_names(line, "forbidden_rvg_edges[1]", "not an RVG edge")


def test_forbidden_edge_malformed(tmp_path, capsys):
    text = feature([L_RING], {"forbidden_rvg_edges": [[[1, 1]]]})
    line = error_line(*run_info(tmp_path, capsys, text))
    assert_names(line, "forbidden_rvg_edges[0]", "pair of points")


def test_forbidding_a_real_rvg_edge_works(tmp_path, capsys):
    s = summary_of(tmp_path, capsys, bundled_with("spike", forbidden_rvg_edges=[[[-1, 4], [1, 4]]]), "spike.geojson")
    assert s["rvg_edges_before_forbidden"] == 1 and s["rvg_edges"] == 0


# ----------------------------------------------------------------------------------------------
# file-level problems


def test_invalid_json(tmp_path, capsys):
    line = error_line(*run_info(tmp_path, capsys, '{"type": "Feature", "geometry": '))
    assert_names(line, "not valid JSON", "line 1")


def test_feature_collection_with_two_features(tmp_path, capsys):
    f = json.loads(feature([L_RING]))
    text = json.dumps({"type": "FeatureCollection", "features": [f, f]})
    line = error_line(*run_info(tmp_path, capsys, text))
    assert_names(line, "FeatureCollection", "exactly one Feature", "2")


def test_empty_feature_collection(tmp_path, capsys):
    line = error_line(*run_info(tmp_path, capsys, json.dumps({"type": "FeatureCollection", "features": []})))
    assert_names(line, "exactly one Feature", "0")


def test_multipolygon(tmp_path, capsys):
    line = error_line(*run_info(tmp_path, capsys, feature([[L_RING]], gtype="MultiPolygon")))
    assert_names(line, "must be a Polygon", "MultiPolygon")


def test_geometry_missing(tmp_path, capsys):
    text = json.dumps({"type": "Feature", "properties": {}, "geometry": None})
    line = error_line(*run_info(tmp_path, capsys, text))
    assert_names(line, "must be a Polygon")


def test_wrong_geojson_type(tmp_path, capsys):
    line = error_line(*run_info(tmp_path, capsys, json.dumps({"type": "Point", "coordinates": [0, 0]})))
    assert_names(line, "Feature or FeatureCollection", "Point")


def test_unknown_file_path(tmp_path, capsys):
    line = error_line(*run_cli(["info", str(tmp_path / "no_such_map.geojson")], capsys))
    assert_names(line, "map file not found", "no_such_map.geojson")


def test_unknown_bundled_map_name(capsys):
    line = error_line(*run_cli(["info", "no_such_map"], capsys))
    assert_names(line, "unknown map 'no_such_map'", "l_shape")


def test_not_utf8(tmp_path, capsys):
    path = tmp_path / "latin1.geojson"
    path.write_bytes(feature([L_RING], {"name": "caf\u00e9"}).encode("latin-1").replace(b"\\u00e9", b"\xe9"))
    line = error_line(*run_cli(["info", str(path)], capsys))
    assert_names(line, "not UTF-8")


def test_invalid_wkt(tmp_path, capsys):
    line = error_line(*run_info(tmp_path, capsys, "POLYGON ((0 0, 1 0, 1 1", "bad.wkt"))
    assert_names(line, "not valid WKT")


def test_wkt_not_a_polygon(tmp_path, capsys):
    line = error_line(*run_info(tmp_path, capsys, "LINESTRING (0 0, 1 1)", "line.wkt"))
    assert_names(line, "must be a POLYGON", "LineString")


def test_wkt_empty_polygon(tmp_path, capsys):
    line = error_line(*run_info(tmp_path, capsys, "POLYGON EMPTY", "empty.wkt"))
    assert_names(line, "empty")


def test_valid_wkt_loads(tmp_path, capsys):
    wkt = "POLYGON ((0 0, 2 0, 2 1, 1 1, 1 2, 0 2, 0 0))"
    code, out, err = run_info(tmp_path, capsys, wkt, "l.wkt")
    assert code == 0, err
    assert "Traceback" not in out + err and "error" not in err
    assert "regions" in out and "reflex vertices" in out
    s = summary_of(tmp_path, capsys, wkt, "l.wkt")
    assert s == summary_of(tmp_path, capsys, feature([L_RING]), "l.geojson")
    assert s["reflex_vertices"] == 1 and s["regions"] == 3


def test_valid_wkt_with_hole_loads(tmp_path, capsys):
    wkt = "POLYGON ((0 0, 4 0, 4 4, 0 4, 0 0), (1 1, 1 2, 2 2, 2 1, 1 1))"
    s = summary_of(tmp_path, capsys, wkt, "h.wkt")
    assert s["holes"] == 1 and s["reflex_vertices"] == 4 and s["area"] == pytest.approx(15.0)


# ----------------------------------------------------------------------------------------------
# repaired defects: warnings, same geometry as the clean map


def test_duplicate_vertices_removed_with_warning(tmp_path, capsys):
    dup = [[0, 0], [2, 0], [2, 0], [2, 1], [1, 1], [1, 1], [1, 2], [0, 2], [0, 0], [0, 0]]
    code, out, err = run_info(tmp_path, capsys, feature([dup]), "dup.geojson")
    assert code == 0, err
    warnings = [ln for ln in err.splitlines() if ln.startswith("pe-jax: warning:")]
    assert len(warnings) == 3, err  # two consecutive duplicates and a doubled closing point
    assert all("duplicate" in w for w in warnings)
    assert any("(2, 0)" in w for w in warnings) and any("(1, 1)" in w for w in warnings)
    assert summary_of(tmp_path, capsys, feature([dup]), "dup.geojson") == summary_of(
        tmp_path, capsys, feature([L_RING]), "clean.geojson"
    )


def test_duplicate_vertex_in_hole_removed_with_warning(tmp_path, capsys):
    hole = [[1, 1], [1, 2], [1, 2], [2, 2], [2, 1], [1, 1]]
    code, out, err = run_info(tmp_path, capsys, feature([SQUARE, hole]), "duph.geojson")
    assert code == 0, err
    assert_names(err, "pe-jax: warning: hole 1", "duplicate", "(1, 2)")
    assert summary_of(tmp_path, capsys, feature([SQUARE, hole]), "a.geojson") == summary_of(
        tmp_path, capsys, feature([SQUARE, HOLE_A]), "b.geojson"
    )


def test_collinear_vertices_merged_with_warning(tmp_path, capsys):
    coll = [[0, 0], [1, 0], [2, 0], [2, 1], [1.5, 1], [1, 1], [1, 2], [0, 2], [0, 1], [0, 0]]
    code, out, err = run_info(tmp_path, capsys, feature([coll]), "coll.geojson")
    assert code == 0, err
    warnings = [ln for ln in err.splitlines() if ln.startswith("pe-jax: warning:")]
    assert len(warnings) == 3, err
    assert all("collinear" in w for w in warnings)
    for xy in ("(1, 0)", "(1.5, 1)", "(0, 1)"):
        assert any(xy in w for w in warnings), (xy, warnings)
    assert summary_of(tmp_path, capsys, feature([coll]), "coll.geojson") == summary_of(
        tmp_path, capsys, feature([L_RING]), "clean.geojson"
    )


def test_clockwise_exterior_normalised(tmp_path, capsys):
    cw = L_RING[::-1]
    code, out, err = run_info(tmp_path, capsys, feature([cw]), "cw.geojson")
    assert code == 0, err
    assert "error" not in err
    assert summary_of(tmp_path, capsys, feature([cw]), "cw.geojson") == summary_of(
        tmp_path, capsys, feature([L_RING]), "ccw.geojson"
    )


def test_counter_clockwise_hole_normalised(tmp_path, capsys):
    ccw_hole = HOLE_A[::-1]
    assert summary_of(tmp_path, capsys, feature([SQUARE[::-1], ccw_hole]), "a.geojson") == summary_of(
        tmp_path, capsys, feature([SQUARE, HOLE_A]), "b.geojson"
    )


def test_unclosed_ring_repaired_with_warning(tmp_path, capsys):
    """Issue 13 bug 9: an unclosed GeoJSON ring is closed, with a warning naming the ring."""
    code, out, err = run_info(tmp_path, capsys, feature([SQUARE, HOLE_A[:-1]]), "open.geojson")
    assert code == 0, err
    assert_names(err, "pe-jax: warning: hole 1", "not closed")
    assert summary_of(tmp_path, capsys, feature([L_RING[:-1]]), "open.geojson") == summary_of(
        tmp_path, capsys, feature([L_RING]), "closed.geojson"
    )


def test_point_in_a_hole_names_the_hole(tmp_path, capsys):
    """Issue 13 bug 9: a start inside an obstacle says which hole, not "outside the map"."""
    path = tmp_path / "holed.geojson"
    path.write_text(feature([SQUARE, HOLE_A]))
    inside_hole = (1.5, 1.5)  # the centre of HOLE_A
    line = error_line(*run_cli(["geodesic", str(path), *map(str, inside_hole), "0.1", "0.1"], capsys))
    assert_names(line, "the first point", "inside hole 1", "obstacle")


def test_directory_as_map(tmp_path, capsys):
    """Issue 13 bug 9: a directory given as the map says so (not "map file not found")."""
    line = error_line(*run_cli(["info", str(tmp_path)], capsys))
    assert_names(line, str(tmp_path), "is a directory")


# ----------------------------------------------------------------------------------------------
# pe-jax geodesic with points outside the map


@pytest.mark.parametrize(
    "args, needles",
    [
        (["0.5", "0.5", "1.5", "1.5"], ["the second point", "(1.5, 1.5)", "outside the map 'l_shape'"]),
        (["-1", "0.5", "0.5", "0.5"], ["the first point", "(-1, 0.5)", "outside the map"]),
        (["nan", "0.5", "0.5", "0.5"], ["the first point", "outside the map"]),
        (["one", "0.5", "0.5", "0.5"], ["the first point", "two numbers", "one"]),
    ],
)
def test_geodesic_point_outside(args, needles, capsys):
    line = error_line(*run_cli(["geodesic", "l_shape", *args], capsys))
    assert_names(line, *needles)


def test_geodesic_points_inside(capsys):
    # (0.5, 1.5) sees (1.5, 0.5) past the reflex vertex (1, 1); (0.5, 1.9) does not see (1.9, 0.5)
    code, out, err = run_cli(["geodesic", "l_shape", "0.5", "1.5", "1.5", "0.5", "--json"], capsys)
    assert code == 0, err
    d = json.loads(out)
    assert d["distance"] == pytest.approx(2**0.5) and len(d["path"]) == 2
    code, out, err = run_cli(["geodesic", "l_shape", "0.5", "1.9", "1.9", "0.5", "--json"], capsys)
    assert code == 0, err
    d = json.loads(out)
    assert d["path"] == [[0.5, 1.9], [1.0, 1.0], [1.9, 0.5]]
    assert d["distance"] == pytest.approx(2 * (0.5**2 + 0.9**2) ** 0.5)


# ----------------------------------------------------------------------------------------------
# regressions: bugs found while writing these tests (fixed in a070f47)


def test_feature_collection_features_not_a_list(tmp_path, capsys):
    # was an uncaught TypeError
    line = error_line(*run_info(tmp_path, capsys, json.dumps({"type": "FeatureCollection", "features": 5})))
    assert_names(line, "features", "must be a list")


@pytest.mark.parametrize("key", ["scenarios", "forbidden_rvg_edges"])
def test_list_properties_not_a_list(key, tmp_path, capsys):
    # was an uncaught TypeError
    line = error_line(*run_info(tmp_path, capsys, feature([L_RING], {key: 5})))
    assert_names(line, key, "must be a list")


def test_build_error_is_the_only_stderr_line(tmp_path, capsys):
    # the progress display used to write a blank line to a non-terminal stderr
    code, out, err = run_info(tmp_path, capsys, bundled_with("zigzag4", forbidden_rvg_edges=[[[11, 10], [5, 1]]]))
    assert code == 2
    assert err.startswith("pe-jax: error:") and err.count("\n") == 1, repr(err)


def test_successful_info_writes_nothing_to_stderr(tmp_path, capsys):
    code, out, err = run_info(tmp_path, capsys, feature([L_RING]))
    assert code == 0 and err == "", repr(err)


@pytest.mark.parametrize("text", ["", "   \n"], ids=["empty", "blank"])
def test_empty_geojson_file(text, tmp_path, capsys):
    # was parsed as WKT: "not valid WKT: ParseException: ..."
    line = error_line(*run_info(tmp_path, capsys, text, "map.geojson"))
    assert_names(line, "empty")
    assert "WKT" not in line


def test_geojson_with_byte_order_mark(tmp_path, capsys):
    code, out, err = run_info(tmp_path, capsys, "\ufeff" + feature([L_RING]), "bom.geojson")
    assert code == 0, err


def test_huge_coordinates(tmp_path, capsys):
    # overflowed: RuntimeWarnings on stderr and "fewer than 3 distinct vertices"
    big = 1e308
    text = feature([[[-big, -big], [big, -big], [big, big], [-big, big], [-big, -big]]])
    line = error_line(*run_info(tmp_path, capsys, text))
    assert_names(line, "exterior ring", "vertex 0", "coordinate beyond")


@pytest.mark.parametrize("value", ['"11"', "[true, false]"], ids=["string", "booleans"])
def test_scenario_point_must_be_numbers(value, tmp_path, capsys):
    # "11" was read digit by digit as (1, 1)
    text = feature([L_RING], {"scenarios": [scenario(evader="X")]}).replace('"X"', value)
    line = error_line(*run_info(tmp_path, capsys, text))
    assert_names(line, "evader", "[x, y] pair")


def test_scenario_speed_must_be_a_number(tmp_path, capsys):
    line = error_line(*run_info(tmp_path, capsys, feature([L_RING], {"scenarios": [scenario(ve="1")]})))
    assert_names(line, "ve", "number")


def test_coordinates_stay_readable_away_from_the_origin():
    """Issue 13: 4 significant digits printed every point of a map near (1000, -500) as (1000, -500)."""
    from pe_jax_cli.geometry_commands import coordinates

    assert coordinates((1000.12345, -500.5), 50.0) == "(1000.123, -500.500)"
    assert coordinates((1000.12345, -500.5), 50.0) != coordinates((1000.1245, -500.5), 50.0)
    assert coordinates((3.0, 4.5), 14.0) == "(3.000, 4.500)"


def test_map_far_from_the_origin_warns(tmp_path, capsys):
    """Issue 13: a map far from the origin loses float32 precision. A 4-unit square at (1e6, 1e6): float32
    resolves 0.06 there, far above the kernel's tolerance 8e-5; at (1000, -500) a 55-unit map is fine."""
    far = [[x + 1e6, y + 1e6] for x, y in SQUARE]
    code, out, err = run_info(tmp_path, capsys, feature([far]), "far.geojson")
    assert code == 0, err
    assert_names(err, "pe-jax: warning:", "far from the origin", "JAX_ENABLE_X64")
    near = [[55 * x / 4 + 1000, 55 * y / 4 - 500] for x, y in SQUARE]
    code, out, err = run_info(tmp_path, capsys, feature([near]), "near.geojson")
    assert code == 0 and "far from the origin" not in err, err
