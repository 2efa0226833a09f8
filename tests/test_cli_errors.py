"""Regression tests for the command-line bugs a new user met (issue 13): every bad value gets one
error line naming the option, before anything is built; coordinates may begin with a minus sign;
pictures are written in the format their extension names; a run on a map that is not bundled can be
drawn again (figures resolves the map from its source, not its name)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from pe_jax_cli import join_negative_values, main

MAPS = Path(__file__).resolve().parents[1] / "sims" / "maps"


@pytest.mark.parametrize("argv,option,says", [
    (["simulate", "spike", "--vp", "1", "--ve", "1", "--seed", "-1"], "--seed", "is not a seed in [0, 2⁶³)"),
    (["simulate", "spike", "--vp", "1", "--ve", "1", "--seed", "99999999999999999999"], "--seed", "is not a seed"),
    (["simulate", "spike", "--vp", "1", "--ve", "1", "-n", "0"], "-n/--n", "is not a whole number ≥ 1"),
    (["simulate", "spike", "--vp", "1", "--ve", "1", "--headings", "0"], "--headings", "is not a whole number ≥ 1"),
    (["simulate", "spike", "--vp", "1", "--ve", "1", "--turn-sigma", "-1"], "--turn-sigma", "is not a number ≥ 0"),
    (["simulate", "spike", "--vp", "-1", "--ve", "1"], "--vp", "is not a positive number"),
    (["critical-ratio", "spike", "--resolution", "0"], "--resolution", "is not a positive number"),
    (["critical-ratio", "spike", "--resolution", "-0.1"], "--resolution", "is not a positive number"),
    (["sweep", "spike", "--ratios", "1,2", "--chunk", "0", "-o", "unused"], "--chunk", "is not a whole number ≥ 1"),
])
def test_bad_numbers_are_one_error_line_naming_the_option(argv, option, says, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"argument {option}:" in err and says in err and "Traceback" not in err


def test_coordinates_may_begin_with_a_minus_sign():
    assert join_negative_values(["simulate", "m", "--start", "-5.5,3,-4.5,-0.5", "--waypoints", "-1,2 3,4"]) == [
        "simulate", "m", "--start=-5.5,3,-4.5,-0.5", "--waypoints=-1,2 3,4"]
    # a plain option after --start is left alone (argparse then says --start needs a value)
    assert join_negative_values(["--start", "--force"]) == ["--start", "--force"]


def test_draw_writes_the_format_its_extension_names(tmp_path, capsys):
    assert main(["draw", "l_shape", "-o", str(tmp_path / "m.jpg")]) == 0
    assert (tmp_path / "m.jpg").read_bytes()[:3] == b"\xff\xd8\xff"  # JPEG, not PNG bytes
    assert main(["draw", "l_shape", "-o", str(tmp_path / "m.svg")]) == 0
    assert b"<svg" in (tmp_path / "m.svg").read_bytes()[:400]
    assert main(["draw", "l_shape", "-o", str(tmp_path / "m.bmp")]) == 2
    assert "the extension '.bmp' names none of them" in capsys.readouterr().err
    assert not (tmp_path / "m.bmp").exists()


@pytest.fixture(scope="module")
def own_map_run(tmp_path_factory):
    """A traced run on a copy of l_shape under another file name (not a bundled map). → (map, run dir)"""
    tmp = tmp_path_factory.mktemp("own_map")
    mine = tmp / "my_floor.geojson"
    shutil.copy(MAPS / "l_shape.geojson", mine)
    run = tmp / "run"
    assert main(["simulate", str(mine), "--vp", "1.2", "--ve", "1", "-n", "2", "--steps", "12", "--trace-stride", "1",
                 "--geodesic", "exact", "-o", str(run)]) == 0
    return mine, run


def test_figures_refuses_bad_snapshots_before_drawing(own_map_run, capsys):
    """Bug 3: `--snapshots a,b` failed with a traceback after the geometry had been built."""
    _, run = own_map_run
    assert main(["figures", str(run), "--snapshots", "a,b"]) == 2
    assert "--snapshots" in capsys.readouterr().err
    assert not (run / "threat_times.png").exists()


@pytest.mark.parametrize("gif", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_figures_of_a_map_that_is_not_bundled(own_map_run, tmp_path, monkeypatch, gif):
    """Bug 1: figures resolved summary['map'] (the map's name), so a run on one's own file failed after
    threat_times.png was written. The summary records the map's source; snapshots and the GIF work."""
    mine, run = own_map_run
    summary = json.loads((run / "summary.json").read_text())
    assert Path(summary["map_source"]) == mine  # its name is the file's "name" property: l_shape
    monkeypatch.chdir(tmp_path)  # no bundled map of that name, wherever the command runs
    assert main(["figures", str(run), "--snapshots", "0,6", "--force"] + (["--gif"] if gif else [])) == 0
    assert (run / "snapshots-t0.png").exists() and (not gif or any(run.glob("*.gif")))


def test_a_start_without_surveillance_is_refused(tmp_path, capsys):
    """Bug 4: a start the pursuer does not see was counted as an escape at step 1; now it is refused
    (before anything is built), and waypoints given to another evader draw a warning (bug 9)."""
    out = tmp_path / "run"
    code = main(["simulate", "spike", "--vp", "1", "--ve", "1", "--start", "-5.5,6,5.5,6", "--waypoints", "1,1",
                 "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "does not keep the evader at (-5.5, 6) under strong mutual visibility" in err
    assert "--waypoints is ignored by the random_walk evader" in err
    assert not out.exists()


def test_critical_ratio_refuses_a_resolution_that_never_ends(geometry):
    """Bug 2: a bisection to resolution 0 never returned; the API refuses it as the CLI does."""
    from precompute.errors import PeJaxError
    from precompute.omega import critical_ratio

    with pytest.raises(PeJaxError, match="positive resolution"):
        critical_ratio(geometry("l_shape"), resolution=0.0)
