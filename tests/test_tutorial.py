"""docs/tutorial.py runs as plain Python (as `python docs/tutorial.py` or a notebook's cells would) and
writes every picture and table it promises.

The quick variant (PE_JAX_TUTORIAL_QUICK=1: 16 trajectories of 20 steps, one ratio) is in the CI set;
its cost is the kernel's two compilations on the tutorial's map (the traced batch and the sweep's
untraced one). The tutorial at its own sizes is ``-m slow``.
"""

from __future__ import annotations

import runpy
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TUTORIAL = ROOT / "docs" / "tutorial.py"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
#: what the tutorial writes in its output directory
OUTPUTS = ("partition.png", "trajectories.png", "trajectories.geojson", "summary.json", "sweep/summary.csv",
           "sweep/manifest.json", "sweep/escape_probability.png", "sweep/survival.png")


def _run_tutorial(tmp_path, monkeypatch, quick: bool) -> Path:
    out = tmp_path / "out"
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("PE_JAX_TUTORIAL_OUT", str(out))
    monkeypatch.setenv("PE_JAX_TUTORIAL_QUICK", "1" if quick else "0")
    monkeypatch.delenv("PE_JAX_TUTORIAL_MAP", raising=False)
    monkeypatch.chdir(tmp_path)  # anything written relative to the working directory lands here
    runpy.run_path(str(TUTORIAL), run_name="__main__")
    for name in OUTPUTS:
        f = out / name
        assert f.is_file() and f.stat().st_size > 0, name
        if f.suffix == ".png":
            assert f.read_bytes()[:8] == PNG_MAGIC, name
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    return out


def test_tutorial_quick(tmp_path, monkeypatch, capsys):
    import json

    out = _run_tutorial(tmp_path, monkeypatch, quick=True)
    printed = capsys.readouterr().out
    assert "P(escape" in printed and "Vp/Ve = 1.5" in printed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["map"] == "gallery" and summary["n"] == 16 and summary["parameters"]["steps"] == 20
    assert summary["map_sha256"] and summary["pe_jax_version"] and summary["seed"] == 0
    lines = json.loads((out / "trajectories.geojson").read_text())
    assert lines["type"] == "FeatureCollection" and lines["features"]
    assert lines["metadata"]["map_sha256"] == summary["map_sha256"]


@pytest.mark.slow
def test_tutorial_full_size(tmp_path, monkeypatch):
    _run_tutorial(tmp_path, monkeypatch, quick=False)


def test_tutorial_is_a_jupytext_percent_script():
    """Cells are `# %%` (code) and `# %% [markdown]` (text, every line a comment), after a jupytext
    header; the example map it reads is in the repository."""
    text = TUTORIAL.read_text()
    assert text.startswith("# ---\n# jupyter:\n#   jupytext:\n") and "format_name: percent" in text
    cells = text.split("\n# %%")[1:]
    markdown = [c for c in cells if c.startswith(" [markdown]")]
    assert len(markdown) >= 5 and len(cells) - len(markdown) >= 5
    for c in markdown:
        body = [line for line in c.splitlines()[1:] if line.strip()]
        assert all(line.startswith("#") for line in body), c[:80]
    assert (ROOT / "docs" / "examples" / "gallery.geojson").is_file()
