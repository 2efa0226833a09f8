"""sims.draw writes readable PNGs of a map's geometry; ``pe-jax draw`` never overwrites silently."""

from __future__ import annotations

import pytest
import shapely
from matplotlib.figure import Figure

from helpers import geometry
from pe_jax.cli import EXIT_USER_ERROR, main
from precompute.errors import PeJaxError
from sims.draw import draw_map, figure_size, label_points, plot_map

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _is_png(path) -> bool:
    data = path.read_bytes()
    return len(data) > 1000 and data[:8] == PNG_MAGIC


@pytest.mark.parametrize("name", ["l_shape", "spike"])
@pytest.mark.parametrize("options", [{}, {"mvg_of": 0, "rvg": True, "labels": True}])
def test_draw_map_writes_png(tmp_path, name, options):
    geom = geometry(name)
    out = draw_map(geom, tmp_path / "sub" / f"{name}.png", **options)
    assert out == tmp_path / "sub" / f"{name}.png"
    assert _is_png(out)


def test_draw_map_every_region_of_spike(tmp_path):
    geom = geometry("spike")
    for k in range(geom.num_regions):
        assert _is_png(draw_map(geom, tmp_path / f"mvg{k}.png", mvg_of=k, rvg=True, labels=True))


def test_draw_map_onto_given_axes(tmp_path):
    geom = geometry("l_shape")
    fig = Figure(figsize=(4, 4))  # no canvas attached: savefig finds one for PNG
    ax = fig.add_subplot()
    out = draw_map(geom, tmp_path / "l.png", labels=True, ax=ax)
    assert _is_png(out)
    assert ax.get_title().startswith("l_shape")


def test_plot_map_rejects_unknown_region():
    geom = geometry("l_shape")
    fig = Figure()
    with pytest.raises(PeJaxError, match="regions 0..2"):
        plot_map(fig.add_subplot(), geom, mvg_of=geom.num_regions)


def test_label_points_inside_their_regions():
    geom = geometry("zigzag4")
    xy, radius = label_points(geom)
    assert xy.shape == (geom.num_regions, 2) and (radius > 0).all()
    for (x, y), r in zip(xy, geom.regions):
        assert r.buffer(1e-9).contains(shapely.Point(x, y))


def test_figure_size_follows_aspect_ratio():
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
