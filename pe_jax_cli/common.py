"""What every command shares: loading a map (with its repair warnings), building its geometry with a
progress display, a run's progress (a bar on a terminal, lines in a log), one-line refusals to
overwrite, speed checks."""

from __future__ import annotations

import sys
import time
from contextlib import nullcontext
from pathlib import Path

from rich.console import Console
from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

from precompute.build import STAGES, cached_geometry
from precompute.errors import PeJaxError
from sims.maps import resolve_map
from sims.sweep.run import clock

__all__ = ["StepReport", "build", "console", "load", "nullcontext", "point", "refuse_overwrite", "speeds",
           "status"]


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


class StepReport:
    """Progress through a run of ``n`` trajectories × ``steps`` steps in chunks of ``chunk``, fed by
    :func:`pe_jax.simulate.run`'s ``on_steps(done, total)`` (trajectory-steps, after every segment of
    the time scan): it moves the rich ``progress`` bar's ``task`` (a field ``at`` says where the run
    is) or, with ``lines`` (a log: stderr is not a terminal), prints one line per chunk to ``stream``
    (default stderr), one per segment when the run is a single chunk."""

    def __init__(self, n: int, steps: int, chunk: int, progress=None, task=None, lines: bool = False,
                 label: str = "simulate", stream=None):
        self.n, self.steps, self.chunk = int(n), int(steps), int(chunk)
        self.chunks = -(-self.n // self.chunk)
        self.progress, self.task, self.lines, self.label = progress, task, lines, label
        self.stream = stream
        self.t0 = time.perf_counter()

    def where(self, done: int) -> tuple[int, int, int]:
        """(first, last) trajectory of the chunk that ``done`` trajectory-steps reach into, and its step."""
        c = max(int(done) - 1, 0) // (self.chunk * self.steps)
        a, b = c * self.chunk, min((c + 1) * self.chunk, self.n)
        return a, b - 1, (int(done) - a * self.steps) // (b - a)

    def __call__(self, done: int, total: int) -> None:
        a, b, k = self.where(done)
        at = f"trajectories {a}–{b} of {self.n}, step {k}/{self.steps}"
        if self.progress is not None:  # short, for an 80-column terminal: the chunk only when there are several
            short = f"step {k}/{self.steps}" + (f" of {a}–{b}" if self.chunks > 1 else "")
            self.progress.update(self.task, completed=done, total=total, at=short)
        if self.lines and (self.chunks == 1 or k == self.steps):
            f = done / total if total else 1.0
            spent = time.perf_counter() - self.t0
            eta = spent * (1 - f) / f if f > 0 else None
            print(f"{self.label}: {100 * f:3.0f} % ({at}), {clock(spent)} elapsed, eta {clock(eta)}",
                  file=self.stream or sys.stderr, flush=True)
