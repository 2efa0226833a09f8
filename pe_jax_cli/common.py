"""What every command shares: loading a map (with its repair warnings), building its geometry with a
progress display, one-line refusals to overwrite, speed checks."""

from __future__ import annotations

import sys
from contextlib import nullcontext
from pathlib import Path

from rich.console import Console
from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

from precompute.build import STAGES, cached_geometry
from precompute.errors import PeJaxError
from sims.maps import resolve_map

__all__ = ["build", "console", "load", "nullcontext", "point", "refuse_overwrite", "speeds", "status"]


def console() -> Console:
    """The console of progress displays and messages: stderr, so that stdout stays data."""
    return Console(stderr=True, highlight=False)


def status(text: str, enabled: bool = True):
    """A spinner on stderr while a block runs, or nothing in pipes, logs and CI."""
    c = console()
    return c.status(text, spinner="dots") if enabled and c.is_terminal else nullcontext()


def load(map_arg: str, quiet: bool = False):
    spec = resolve_map(map_arg)
    if not quiet:
        for w in spec.warnings:
            print(f"pe-jax: warning: {w}", file=sys.stderr)
    return spec


def build(spec, quiet: bool = False):
    """build_geometry with a per-stage progress display on stderr."""
    out = console()
    if quiet or not out.is_terminal:  # no progress noise in pipes, logs and CI
        return cached_geometry(spec)
    with Progress(
        SpinnerColumn(),
        TextColumn("[bold]{task.description}"),
        TextColumn("{task.completed}/{task.total} stages"),
        TimeElapsedColumn(),
        console=out,
        transient=True,
    ) as progress:
        task = progress.add_task(f"{spec.name}: geometry", total=len(STAGES))
        seen: list[str] = []

        def on_stage(name: str) -> None:
            if seen:
                progress.advance(task)
            seen.append(name)
            progress.update(task, description=f"{spec.name}: {name}")

        geom = cached_geometry(spec, on_stage=on_stage)
        progress.update(task, completed=len(STAGES))
    return geom


def point(x: str, y: str, what: str) -> tuple[float, float]:
    try:
        p = (float(x), float(y))
    except ValueError:
        raise PeJaxError(f"{what} must be two numbers, got {x!r} {y!r}") from None
    return p


def speeds(args) -> float:
    for name in ("vp", "ve"):
        v = getattr(args, name)
        if not (v > 0 and v < float("inf")):
            raise PeJaxError(f"--{name} must be a positive speed, got {v}")
    return args.vp / args.ve


def refuse_overwrite(path: Path, force: bool) -> None:
    if path.exists() and not force:
        raise PeJaxError(f"{path} exists; pass --force to overwrite it")
