"""The README's "A short tour" commands, run as a user would after a fresh clone's install: the
installed ``pe-jax`` script, in a folder of one's own, on map *files* that are not bundled (a copy of
the bundled map the command names, read from its path; the gallery example of docs/examples where
the command would build office58's distance field or guard field, minutes of work).

Sizes are cut so the tour takes minutes, not hours: at most 16 trajectories and 60 steps, two
ratios, snapshots within the steps; ``reproduce`` runs ``--quick``, ``verify`` one ratio and evader
without refinement, ``bench`` one repeat. The Dask line is left out (it spawns a cluster of worker
processes; tests/test_executors.py runs the Dask executor). Opt-in: ``pytest -m slow``.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from sims.maps import bundled_map_path, bundled_maps

ROOT = Path(__file__).resolve().parent.parent
GALLERY = ROOT / "docs" / "examples" / "gallery.geojson"
MOST_N, MOST_STEPS = 16, 60
#: commands that would build office58's distance or guard field: they run on the gallery instead
HEAVY = {"precompute", "simulate", "bench", "verify", "sweep"}


def tour_commands() -> list[str]:
    """The command lines of the README's first code block after "## A short tour" (continuations
    joined, comments dropped)."""
    text = (ROOT / "README.md").read_text()
    block = text.split("## A short tour", 1)[1].split("```", 2)[1]
    lines, cur = [], ""
    for raw in block.splitlines():
        line = raw.split("  #", 1)[0].rstrip() if "  #" in raw else raw.rstrip()
        if not line.strip():
            continue
        cur = f"{cur} {line.strip()}" if cur else line.strip()
        if cur.endswith("\\"):
            cur = cur[:-1].rstrip()
            continue
        lines.append(cur)
        cur = ""
    return [c for c in lines if c.startswith("pe-jax ")]


def shrink(argv: list[str], maps: dict[str, str]) -> list[str] | None:
    """The command cut to test size on map files (None: left out, see the module docstring)."""
    if "--executor" in argv:
        return None
    command = argv[0]
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else None
        if a in maps:
            out.append(str(GALLERY) if a.startswith("office58") and command in HEAVY else maps[a])
        elif a in ("-n", "--n") and nxt is not None:
            out += [a, str(min(int(nxt), MOST_N))]
            i += 1
        elif a == "--steps" and nxt is not None and nxt.isdigit():
            out += [a, str(min(int(nxt), MOST_STEPS))]
            i += 1
        elif a == "--snapshots" and nxt is not None:
            out += [a, ",".join(sorted({str(min(int(v), MOST_STEPS)) for v in nxt.split(",")}, key=int))]
            i += 1
        elif a == "--ratios" and nxt is not None:
            out += [a, "1.0,1.5"]
            i += 1
        else:
            out.append(a)
        i += 1
    if command == "reproduce" and "--list" not in out:
        out.append("--quick")
    if command == "verify":
        out += ["--ratios", "1.5", "--evader", "random_walk", "--refine-n", "0", "--no-exact", "--draw", "1"]
    if command == "bench":
        out += ["--repeats", "1", "--ref-steps", "3", "--ref-trajectories", "1"]
    return out


def test_tour_parses_into_commands():
    """The tour block is found and every line becomes a command (a fast guard for the slow test)."""
    cmds = tour_commands()
    assert len(cmds) >= 20 and all(re.match(r"pe-jax [a-z-]+", c) for c in cmds)
    assert any("--executor dask" in c for c in cmds)  # the one line the tour test leaves out


@pytest.mark.slow
def test_readme_tour_runs_on_map_files(tmp_path):
    exe = Path(sys.executable).parent / "pe-jax"  # the installed entry point
    assert exe.exists(), f"pe-jax is not installed next to {sys.executable}"
    maps_dir = tmp_path / "my-maps"
    maps_dir.mkdir()
    maps = {}
    for name in bundled_maps():
        copy = maps_dir / f"{name}-copy.geojson"
        shutil.copyfile(bundled_map_path(name), copy)
        maps[name] = str(copy)
    work = tmp_path / "work"
    work.mkdir()
    ran = []
    for cmd in tour_commands():
        argv = shrink(shlex.split(cmd)[1:], maps)
        if argv is None:
            continue
        res = subprocess.run([str(exe), *argv], cwd=work, capture_output=True, text=True, timeout=900,
                             env={**os.environ, "MPLBACKEND": "Agg"})
        assert res.returncode == 0, f"{shlex.join(['pe-jax', *argv])}\n{res.stderr[-2000:]}"
        assert "Traceback" not in res.stderr, res.stderr[-2000:]
        ran.append(argv[0])
    assert len(ran) >= 20
    for made in ("pillar5.png", "mvg.png", "omega.png", "steps.png", "office58.npz", "out/spike/summary.json",
                 "out/wp/traces.parquet", "out/sweep/summary.csv", "out/verify/spike/report.md"):
        assert (work / made).exists(), made
    assert list((work / "out/wp").glob("trajectories-t*.png")) and list((work / "out/wp").glob("*.geojson"))
