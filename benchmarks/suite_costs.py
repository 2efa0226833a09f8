"""Where the test suite's time goes: per test, its wall time and the seconds JAX spent tracing,
lowering and compiling (JAX's monitoring events), and per program the compile seconds.

A pytest plugin and its summary:

    rm -rf out/suite_costs
    JAX_COMPILATION_CACHE_DIR=$(mktemp -d) PYTHONPATH=benchmarks .venv/bin/python -m pytest -n auto \\
        --dist loadfile -p suite_costs
    .venv/bin/python benchmarks/suite_costs.py [out/suite_costs]

Each xdist worker appends one JSON line per test to ``out/suite_costs/<pid>.jsonl``
(``PE_JAX_SUITE_COSTS`` names another folder). Subprocesses (the CLI tests, Dask workers, the
sharding test) are not counted: their seconds show only in their tests' wall time.
"""

from __future__ import annotations

import collections
import glob
import json
import os
import sys
import time
from pathlib import Path

import pytest

TRACE, LOWER, COMPILE = ("/jax/core/compile/" + e for e in
                         ("jaxpr_trace_duration", "jaxpr_to_mlir_module_duration", "backend_compile_duration"))
_events: collections.Counter = collections.Counter()
_programs: collections.Counter = collections.Counter()
_listening = False


def _folder() -> Path:
    return Path(os.environ.get("PE_JAX_SUITE_COSTS", "out/suite_costs"))


def _listen(event: str, duration: float, **kw) -> None:
    _events[event] += duration
    if event == COMPILE:
        _programs[kw.get("fun_name", "?")] += duration


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    global _listening
    if not _listening:
        import jax.monitoring

        jax.monitoring.register_event_duration_secs_listener(_listen)
        _listening = True
    _events.clear()
    _programs.clear()
    start = time.perf_counter()
    yield
    row = {"test": item.nodeid, "wall_s": time.perf_counter() - start, "trace_s": _events[TRACE],
           "lower_s": _events[LOWER], "compile_s": _events[COMPILE], "programs": dict(_programs)}
    _folder().mkdir(parents=True, exist_ok=True)
    with open(_folder() / f"{os.getpid()}.jsonl", "a") as f:
        f.write(json.dumps(row) + "\n")


def summarize(folder: Path, top: int = 15) -> None:
    rows = [json.loads(line) for p in glob.glob(str(folder / "*.jsonl")) for line in open(p)]
    if not rows:
        sys.exit(f"no measurements in {folder}: run pytest with -p suite_costs first")
    total = {k: sum(r[k] for r in rows) for k in ("wall_s", "trace_s", "lower_s", "compile_s")}
    print(f"{len(rows)} tests, {total['wall_s']:.0f} worker-seconds: XLA compile {total['compile_s']:.0f} s, "
          f"tracing {total['trace_s']:.0f} s (nested traces counted in each), lowering {total['lower_s']:.0f} s")
    files: dict = collections.defaultdict(collections.Counter)
    for r in rows:
        f = files[r["test"].split("::")[0]]
        f.update({"wall_s": r["wall_s"], "compile_s": r["compile_s"], "trace_s": r["trace_s"], "tests": 1})
    print("\nper file: wall s, compile s, trace s, tests")
    for name, c in sorted(files.items(), key=lambda kv: -kv[1]["wall_s"])[:top]:
        print(f"  {c['wall_s']:7.1f} {c['compile_s']:7.1f} {c['trace_s']:7.1f} {c['tests']:4d}  {name}")
    programs: collections.Counter = collections.Counter()
    for r in rows:
        programs.update(r["programs"])
    print("\nper program: compile s")
    for name, s in programs.most_common(top):
        print(f"  {s:7.1f}  {name}")


if __name__ == "__main__":
    summarize(Path(sys.argv[1]) if len(sys.argv) > 1 else _folder())
