"""A sweep's ``manifest.json``: the parameters that identify the sweep (:data:`PARAM_KEYS`,
:func:`sweep_params`), the requested ratios and pairs, every finished point with its summary row and
wall time, the critical ratio, the tensors' timings and every invocation.

Resuming (:func:`open_manifest`): a manifest whose parameters match is continued (its finished points
are reused); any other parameter refuses to run without ``force`` and, with it, starts over
(:func:`start_over` removes what a sweep writes, and nothing else).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from pe_jax.spec import RunSpec
from precompute.errors import PeJaxError

MANIFEST_FORMAT = 1

#: Parameters that identify a sweep: a finished point is reused only if all of them match.
PARAM_KEYS = ("map", "map_sha256", "n", "steps", "dt", "seed", "ve", "scenario", "starts", "geodesic",
              "n_headings", "evader_headings", "turn_sigma", "waypoints", "method", "x64", "backend",
              "pe_jax_version", "jax_version", "guard", "source")
#: Parameters added after manifests were first written, with the value an older manifest meant.
LATER_KEYS = {"guard": "none"}

#: The files a sweep writes in its directory, besides ``runs/``.
OUTPUTS = ("summary.csv", "escape_probability.png", "escape_time.png", "survival.png", "manifest.json")


def sweep_params(run: RunSpec, *, map_name: str, map_sha256: str, x64: bool, backend: str, pe_jax_version: str,
                 jax_version: str, source: str) -> dict:
    """The manifest's ``params`` (:data:`PARAM_KEYS`, in that order) of a sweep of ``run``'s settings
    (its speed ratio and policy pair are the points', not the sweep's): ``starts`` is None with a
    scenario, the waypoints are lists, the tensors are always built by the fixed-point method.
    ``source``: the fingerprint of the pe_jax and precompute sources (sims.sweep.executors
    .source_fingerprint), since code with the same version string can give other numbers."""
    return {
        "map": map_name, "map_sha256": map_sha256, "n": run.n, "steps": run.steps, "dt": run.dt,
        "seed": run.seed, "ve": run.ve, "scenario": run.scenario,
        "starts": None if run.scenario is not None else run.starts,
        "geodesic": run.geodesic, "n_headings": run.n_headings, "evader_headings": run.evader_headings,
        "turn_sigma": run.turn_sigma, "waypoints": [list(w) for w in run.waypoints], "method": "fixedpoint",
        "x64": x64, "backend": backend, "pe_jax_version": pe_jax_version, "jax_version": jax_version,
        "guard": run.guard, "source": source,
    }


def write_json(path: Path, obj) -> None:
    """``obj`` as JSON at ``path``, written to a temporary name and renamed."""
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, indent=1, allow_nan=False) + "\n")
    os.replace(tmp, path)


def param_diff(old: dict, new: dict) -> list[str]:
    """'key: old → new' for every parameter of :data:`PARAM_KEYS` that differs."""
    was = lambda k: old.get(k, LATER_KEYS.get(k))  # noqa: E731
    return [f"{k}: {was(k)!r} → {new.get(k)!r}" for k in PARAM_KEYS if was(k) != new.get(k)]


def start_over(out: Path) -> None:
    """Remove what a sweep writes in ``out`` (and nothing else)."""
    shutil.rmtree(out / "runs", ignore_errors=True)
    for name in OUTPUTS:
        (out / name).unlink(missing_ok=True)


def open_manifest(out: Path, params: dict, force: bool) -> dict:
    """The manifest to continue from: the existing one if its parameters match, else a fresh one
    (after removing the old outputs, which needs ``force``)."""
    fresh = {"format": MANIFEST_FORMAT, "params": params, "ratios": [], "pairs": [], "points": {},
             "tensors": {}, "critical_ratio": None, "invocations": []}
    if out.exists() and not out.is_dir():
        raise PeJaxError(f"{out} exists and is not a directory")
    mpath = out / "manifest.json"
    if not mpath.exists():
        stale = [n for n in OUTPUTS if (out / n).exists()] + (["runs/"] if (out / "runs").exists() else [])
        if stale and not force:
            raise PeJaxError(f"{out} holds sweep outputs ({', '.join(stale)}) but no manifest.json; "
                             "pass --force to start over")
        if stale:
            start_over(out)
        return fresh
    try:
        old = json.loads(mpath.read_text())
        if old.get("format") != MANIFEST_FORMAT or not isinstance(old.get("points"), dict):
            raise ValueError("unknown manifest format")
    except (ValueError, OSError) as e:
        if not force:
            raise PeJaxError(f"{mpath} is unreadable ({e}); pass --force to start the sweep over") from None
        start_over(out)
        return fresh
    diff = param_diff(old.get("params", {}), params)
    if diff:
        if not force:
            raise PeJaxError(f"{out} holds a sweep with other parameters ({'; '.join(diff)}); its finished "
                             "points do not apply. Pass --force to start over, or choose another -o DIR")
        start_over(out)
        return fresh
    old.setdefault("tensors", {})
    old.setdefault("invocations", [])
    return old
