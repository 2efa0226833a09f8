"""Compare the guarded S-set pursuer with the others from the same guarded starts (issue 12).

For every map, Vp/Ve ratio (ve = 1) and evader, each pursuer plays the same N trajectories: the same
seed and ``starts="guarded"`` (P_0 in the guarded S set of its start, docs/step.md "The eq. 3.1
guard"), so every pursuer faces the same start states (checked: the script compares each run's
E0/P0 columns with the first pursuer's). The pursuers:

- ``guarded``: the S-set pursuer with ``guard="eq31"``;
- ``s_set``: the S-set pursuer of the thesis (``guard="none"``);
- ``follow`` and ``classic`` (``guard="none"``: the guard only changes their diagnostics).

Per cell: escapes, P(escape) with its Wilson 95 % interval, type-1 and type-2 counts (docs/step.md
"Escape accounting"). Writes into ``--out``:

- ``compare.csv``: tidy, one row per map/ratio/evader/pursuer (map sha256, pe-jax version, seed,
  steps, dt, n, ...), appended cell by cell (``--resume`` skips the cells it already holds);
- ``compare.md``: per evader a table, rows map × ratio, columns the pursuers' P(escape) [interval],
  and whether the guarded pursuer's probability is ≤ every other's within the intervals (guarded
  ci_low ≤ other ci_high for every other pursuer) and by point estimate;
- ``compare.json``: the same rows and the run's settings;
- ``traj/MAP-rRATIO-EVADER-PURSUER.npz``: the per-trajectory columns of every cell (for
  investigating escapes).

Refuses to write into an ``--out`` that already has results unless ``--force`` (start over) or
``--resume`` (continue).
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

import pe_jax  # sets its XLA defaults before JAX is imported (main imports JAX after it)
from pe_jax.spec import RunSpec, default
from precompute.build import build_geometry
from sims.maps import bundled_maps, resolve_map
from sims.stats import wilson_interval

#: the compared pursuers: name → (kernel pursuer policy, guard)
PURSUERS = {
    "guarded": ("s_set", "eq31"),
    "s_set": ("s_set", "none"),
    "follow": ("follow", "none"),
    "classic": ("classic", "none"),
}
EVADERS = ("random_walk", "shortest_escape")
RATIOS = (1.5, 2.0, 3.0)
STARTS = "guarded"

FIELDS = ("map", "map_sha256", "pe_jax_version", "ratio", "vp", "ve", "evader", "pursuer", "policy", "guard",
          "starts", "seed", "steps", "dt", "n", "escaped", "escape_prob", "ci_low", "ci_high", "type1", "type2",
          "type1_ci_low", "type1_ci_high", "escaped_in_s_before", "counterexamples", "escaped_outside_w",
          "escaped_no_region", "start_guarded",
          "first_s_empty", "cause_region", "cause_threat", "cause_guard", "median_escape_step", "starts_sha256",
          "wall_s")
KEY = ("map", "ratio", "evader", "pursuer")
#: columns that must agree between an existing CSV and this run for --resume
SETTINGS = ("seed", "steps", "dt", "n", "starts", "pe_jax_version")


def git_describe() -> str:
    """The source tree's commit (with -dirty for local changes), or "" outside a git checkout."""
    import subprocess

    try:
        return subprocess.run(["git", "describe", "--always", "--dirty"], cwd=Path(__file__).resolve().parents[1],
                              capture_output=True, text=True, timeout=10, check=False).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def starts_digest(res: dict) -> str:
    a = np.stack([res[c] for c in ("E0_x", "E0_y", "P0_x", "P0_y")], axis=1).astype(np.float64)
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()[:16]


def outside_counts(mspec, res: dict) -> tuple[int, int]:
    """(escapes whose final evader position E_n lies outside W beyond the kernel's tolerance, as
    verify's ground truth counts them (sims.verify.outside_w), escapes with no escape region): an
    evader that left the map is counted as escaped by the kernel (no region contains E_n, so no
    region of E_n is seen), which is an artifact of the evader's move, not an escape."""
    from sims.verify import outside_w

    esc = np.nonzero(np.asarray(res["escaped"], dtype=bool))[0]
    E = np.stack([np.asarray(res["E_x"])[esc], np.asarray(res["E_y"])[esc]], -1)
    out = outside_w(mspec, E, x64=np.asarray(res["E_x"]).dtype == np.float64)[1].sum() if len(esc) else 0
    return int(out), int((np.asarray(res["escape_region"])[esc] < 0).sum())


def cell_row(name: str, sha: str, ratio: float, evader: str, pursuer: str, spec: RunSpec, res: dict,
             wall: float, mspec=None) -> dict:
    n = len(res["escaped"])
    esc = np.asarray(res["escaped"], dtype=bool)
    k = int(esc.sum())
    lo, hi = wilson_interval(k, n)
    kind = np.asarray(res["escape_kind"])
    t1, t2 = int((kind == "type1").sum()), int((kind == "type2").sum())
    t1lo, t1hi = wilson_interval(t1, n)
    in_s = esc & np.asarray(res["in_s_before_escape"], dtype=bool)
    slack = np.asarray(res["slack_before_escape"], dtype=float)
    cause = np.asarray(res["first_s_empty_cause"])
    steps_esc = np.asarray(res["escape_step"])[esc]
    return {
        "map": name, "map_sha256": sha, "pe_jax_version": pe_jax.__version__, "ratio": ratio, "vp": spec.vp,
        "ve": spec.ve, "evader": evader, "pursuer": pursuer, "policy": spec.pursuer, "guard": spec.guard,
        "starts": spec.starts, "seed": spec.seed, "steps": spec.steps, "dt": spec.dt, "n": n, "escaped": k,
        "escape_prob": k / n, "ci_low": lo, "ci_high": hi, "type1": t1, "type2": t2, "type1_ci_low": t1lo,
        "type1_ci_high": t1hi, "escaped_in_s_before": int(in_s.sum()),
        "counterexamples": int((in_s & (np.nan_to_num(slack, nan=-np.inf) >= 0)).sum()),
        **dict(zip(("escaped_outside_w", "escaped_no_region"), outside_counts(mspec, res))),
        "start_guarded": int(np.asarray(res["start_guarded"], dtype=bool).sum()),
        "first_s_empty": int((np.asarray(res["first_s_empty_step"]) >= 0).sum()),
        "cause_region": int((cause == "region").sum()), "cause_threat": int((cause == "threat").sum()),
        "cause_guard": int((cause == "guard").sum()),
        "median_escape_step": float(np.median(steps_esc)) if k else "",
        "starts_sha256": starts_digest(res), "wall_s": round(wall, 2),
    }


def traj_path(out: Path, name: str, ratio: float, evader: str, pursuer: str) -> Path:
    return out / "traj" / f"{name}-r{ratio:g}-{evader}-{pursuer}.npz"


def read_rows(path: Path) -> list[dict]:
    """The rows of an existing compare.csv; columns added to this script since it was written are
    filled in from the cell's per-trajectory file (traj/*.npz)."""
    if not path.exists():
        return []
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        if not r.get("escaped_outside_w"):
            with np.load(traj_path(path.parent, r["map"], float(r["ratio"]), r["evader"], r["pursuer"])) as d:
                res = {c: d[c] for c in ("escaped", "E_x", "E_y", "escape_region")}
            r["escaped_outside_w"], r["escaped_no_region"] = outside_counts(resolve_map(r["map"]), res)
    num = {"ratio", "vp", "ve", "dt", "escape_prob", "ci_low", "ci_high", "type1_ci_low", "type1_ci_high", "wall_s"}
    ints = {"seed", "steps", "n", "escaped", "type1", "type2", "escaped_in_s_before", "counterexamples",
            "escaped_outside_w", "escaped_no_region",
            "start_guarded", "first_s_empty", "cause_region", "cause_threat", "cause_guard"}
    for r in rows:
        for c in num:
            r[c] = float(r[c])
        for c in ints:
            r[c] = int(r[c])
        r["median_escape_step"] = float(r["median_escape_step"]) if r["median_escape_step"] else ""
    return rows


def key_of(r: dict) -> tuple:
    return (r["map"], float(r["ratio"]), r["evader"], r["pursuer"])


def fmt_p(r: dict | None) -> str:
    if r is None:
        return "—"
    return f"{r['escape_prob']:.3f} [{r['ci_low']:.3f}, {r['ci_high']:.3f}]"


def verdict(cell: dict) -> tuple[str, bool | None, bool | None]:
    """(text, within intervals, by point) for one map/ratio/evader: is the guarded pursuer's escape
    probability ≤ every other pursuer's? None where a pursuer is missing."""
    g = cell.get("guarded")
    others = [cell.get(p) for p in PURSUERS if p != "guarded"]
    if g is None or any(o is None for o in others):
        return "(incomplete)", None, None
    within = all(g["ci_low"] <= o["ci_high"] for o in others)
    point = all(g["escape_prob"] <= o["escape_prob"] for o in others)
    worse = [p for p in PURSUERS if p != "guarded" and g["ci_low"] > cell[p]["ci_high"]]
    text = f"CI: {'yes' if within else 'NO (' + ', '.join(worse) + ')'}; point: {'yes' if point else 'no'}"
    return text, within, point


def write_reports(out: Path, rows: list[dict], settings: dict) -> None:
    by = {key_of(r): r for r in rows}
    maps = list(dict.fromkeys(r["map"] for r in rows))
    ratios = sorted({float(r["ratio"]) for r in rows})
    evaders = list(dict.fromkeys(r["evader"] for r in rows))
    header = (f"pe-jax {settings['pe_jax_version']} (source {settings.get('git') or 'unknown'}); starts `{STARTS}` "
              f"(the same for every pursuer: seed {settings['seed']}); n = {settings['n']} trajectories per cell, "
              f"{settings['steps']} steps of dt = {settings['dt']:g} (horizon t = {settings['steps'] * settings['dt']:g}); "
              "ve = 1, vp = ratio. P(escape) with its Wilson 95 % interval. Pursuers: guarded = S-set with the eq. 3.1 "
              "guard, s_set = the thesis' S-set pursuer (no guard), follow, classic.")
    legend = ("Last column: is the guarded pursuer's escape probability ≤ every other's? *CI*: within the intervals "
              "(guarded ci_low ≤ other ci_high for every other pursuer; else the pursuers it is worse than are "
              "named); *point*: by point estimate.")
    lines = ["# Pursuers compared from guarded starts", "", header, "", legend, ""]
    verdicts = []
    for ev in evaders:
        lines += [f"## Evader `{ev}`", "", "| map | Vp/Ve | " + " | ".join(PURSUERS) + " | guarded ≤ others |",
                  "|---|---:|" + "---:|" * len(PURSUERS) + "---|"]
        for m in maps:
            for q in ratios:
                cell = {p: by.get((m, q, ev, p)) for p in PURSUERS}
                if all(v is None for v in cell.values()):
                    continue
                text, within, point = verdict(cell)
                verdicts.append({"map": m, "ratio": q, "evader": ev, "within_ci": within, "point": point})
                lines.append(f"| {m} | {q:g} | " + " | ".join(fmt_p(cell[p]) for p in PURSUERS) + f" | {text} |")
        kinds = (f"Escapes (`{ev}`): all = type 1 / type 2, and in parentheses those whose final evader position is "
                 "outside W (the evader left the map; the kernel counts it as escaped):")
        lines += ["", kinds, "",
                  "| map | Vp/Ve | " + " | ".join(PURSUERS) + " |", "|---|---:|" + "---:|" * len(PURSUERS)]
        for m in maps:
            for q in ratios:
                cell = {p: by.get((m, q, ev, p)) for p in PURSUERS}
                if all(v is None for v in cell.values()):
                    continue
                lines.append(f"| {m} | {q:g} | " + " | ".join(
                    "—" if c is None else f"{c['escaped']} = {c['type1']} / {c['type2']}"
                    + (f" ({c['escaped_outside_w']} out of W)" if c.get("escaped_outside_w") else "")
                    for c in cell.values()) + " |")
        lines.append("")
    bad = [v for v in verdicts if v["within_ci"] is False]
    lines += ["## Summary", "",
              f"{len(verdicts)} map/ratio/evader cells; guarded worse than some pursuer beyond the intervals in "
              f"{len(bad)}" + (": " + ", ".join(f"{v['map']} {v['ratio']:g} {v['evader']}" for v in bad) if bad else "")
              + f"; guarded above some pursuer by point estimate in {sum(v['point'] is False for v in verdicts)}.",
              ""]
    (out / "compare.md").write_text("\n".join(lines))
    tmp = out / "compare.json.tmp"
    tmp.write_text(json.dumps({"settings": settings, "pursuers": {k: {"policy": p, "guard": g} for k, (p, g) in
                                                                  PURSUERS.items()},
                               "rows": rows, "verdicts": verdicts}, indent=1, default=str))
    os.replace(tmp, out / "compare.json")


def merge(folders: list[Path], out: Path) -> int:
    """Join the cells of several runs' compare.csv (the first folder's cell wins a duplicate) and
    write the reports; refuses runs with other settings (SETTINGS) or an --out among the inputs."""
    rows: dict[tuple, dict] = {}
    first = None
    for d in folders:
        if d.resolve() == out.resolve():
            print(f"error: --out {out} is one of the folders merged", file=sys.stderr)
            return 2
        for r in read_rows(d / "compare.csv"):
            first = first or r
            bad = [c for c in SETTINGS if str(r[c]) != str(first[c])]
            if bad:
                print(f"error: {d / 'compare.csv'} has other settings ({', '.join(bad)})", file=sys.stderr)
                return 2
            rows.setdefault(key_of(r), r)
    if first is None:
        print("error: no cells in " + ", ".join(str(d) for d in folders), file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    merged = list(rows.values())
    with (out / "compare.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(merged)
    settings = {c: first[c] for c in SETTINGS} | {"seed": int(first["seed"]), "steps": int(first["steps"]),
                                                  "dt": float(first["dt"]), "n": int(first["n"]),
                                                  "merged_from": [str(d) for d in folders], "git": git_describe()}
    write_reports(out, merged, settings)
    log(f"merged {len(merged)} cells from {len(folders)} folders into {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maps", nargs="+", default=None, help="map names or files (default: every bundled map)")
    ap.add_argument("--ratios", nargs="+", type=float, default=list(RATIOS), help="Vp/Ve values (ve = 1)")
    ap.add_argument("--evaders", nargs="+", default=list(EVADERS))
    ap.add_argument("--pursuers", nargs="+", default=list(PURSUERS), choices=list(PURSUERS))
    ap.add_argument("-n", type=int, default=4096, help="trajectories per cell")
    ap.add_argument("--steps", type=int, default=default("steps"))
    ap.add_argument("--dt", type=float, default=default("dt"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--chunk", type=int, default=4096, help="trajectories per kernel batch")
    ap.add_argument("--out", type=Path, default=Path("out/compare"))
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--force", action="store_true", help="overwrite existing results in --out")
    g.add_argument("--resume", action="store_true", help="keep the cells already in compare.csv, run the rest")
    g.add_argument("--merge", nargs="+", type=Path, default=None, metavar="DIR",
                   help="run nothing: join the compare.csv of these folders (runs split over processes or "
                        "machines, same settings) into --out's compare.csv, .md and .json")
    args = ap.parse_args(argv)
    if args.merge:
        return merge(args.merge, args.out)

    mspecs = {}
    for m in args.maps or bundled_maps(large=False):
        sp = resolve_map(m)
        mspecs[sp.name] = sp
    maps = list(mspecs)
    out = args.out
    csv_path = out / "compare.csv"
    existing = [p for p in ("compare.csv", "compare.md", "compare.json") if (out / p).exists()]
    if existing and not (args.force or args.resume):
        print(f"error: {out} already has {', '.join(existing)}; use --resume to continue or --force to overwrite",
              file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    (out / "traj").mkdir(exist_ok=True)
    settings = {"pe_jax_version": pe_jax.__version__, "seed": args.seed, "steps": args.steps, "dt": args.dt,
                "n": args.n, "starts": STARTS, "maps": maps, "ratios": args.ratios, "evaders": args.evaders,
                "pursuers": args.pursuers, "command": " ".join(sys.argv), "python": platform.python_version(),
                "git": git_describe()}
    rows: list[dict] = []
    if args.resume:
        rows = read_rows(csv_path)
        for r in rows:
            bad = [c for c in SETTINGS if str(r[c]) != str(settings[c])]
            if bad:
                print(f"error: {csv_path} was written with other settings ({', '.join(f'{c}={r[c]}' for c in bad)}); "
                      "use --force to start over", file=sys.stderr)
                return 2
        log(f"resuming: {len(rows)} cells already in {csv_path}")
        tmp = csv_path.with_suffix(".csv.tmp")  # rewritten: columns added since are filled in
        with tmp.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=FIELDS)
            w.writeheader()
            w.writerows(rows)
        os.replace(tmp, csv_path)
    else:
        csv_path.unlink(missing_ok=True)
    done = {key_of(r) for r in rows}
    if not csv_path.exists():
        with csv_path.open("w", newline="") as f:
            csv.DictWriter(f, fieldnames=FIELDS).writeheader()

    import jax  # after pe_jax: its XLA flags

    from pe_jax.simulate import cached_tensors, run

    cells = [(m, q, e, p) for m in maps for q in args.ratios for e in args.evaders for p in args.pursuers]
    todo = [c for c in cells if (c[0], float(c[1]), c[2], c[3]) not in done]
    log(f"{len(cells)} cells, {len(cells) - len(todo)} done, {len(todo)} to run; n={args.n} steps={args.steps} "
        f"dt={args.dt} seed={args.seed}; jax devices {jax.devices()}")
    t_all = time.perf_counter()
    ran = 0
    for m in maps:
        mspec = mspecs[m]
        name = m
        if not any(c[0] == m for c in todo):
            continue
        t0 = time.perf_counter()
        geom = build_geometry(mspec)
        log(f"{name}: geometry {time.perf_counter() - t0:.1f} s ({geom.num_regions} regions)")
        for q in args.ratios:
            if not any(c[0] == m and c[1] == q for c in todo):
                continue
            t0 = time.perf_counter()
            tensors, _ = cached_tensors(geom, float(q), 1.0)
            log(f"{name} r={q:g}: tensors {time.perf_counter() - t0:.1f} s")
            ref_digest = next((r["starts_sha256"] for r in rows if r["map"] == name and float(r["ratio"]) == q), None)
            for ev in args.evaders:
                for pname in args.pursuers:
                    if (name, float(q), ev, pname) in done:
                        continue
                    policy, guard = PURSUERS[pname]
                    spec = RunSpec(vp=float(q), ve=1.0, dt=args.dt, steps=args.steps, n=args.n, seed=args.seed,
                                   evader=ev, pursuer=policy, guard=guard, starts=STARTS)
                    t0 = time.perf_counter()
                    res = run(geom, tensors, spec, chunk=args.chunk)
                    wall = time.perf_counter() - t0
                    row = cell_row(name, mspec.sha256, float(q), ev, pname, spec, res, wall, mspec)
                    if ref_digest is None:
                        ref_digest = row["starts_sha256"]
                    elif row["starts_sha256"] != ref_digest:
                        log(f"WARNING {name} r={q:g} {ev} {pname}: starts differ from the other pursuers' "
                            f"({row['starts_sha256']} vs {ref_digest})")
                    np.savez_compressed(traj_path(out, name, float(q), ev, pname), **res)
                    with csv_path.open("a", newline="") as f:
                        csv.DictWriter(f, fieldnames=FIELDS).writerow(row)
                    rows.append(row)
                    done.add(key_of(row))
                    ran += 1
                    write_reports(out, rows, settings)
                    log(f"{name} r={q:g} {ev:15s} {pname:8s} esc {row['escaped']:5d}/{row['n']} "
                        f"p={row['escape_prob']:.4f} [{row['ci_low']:.4f}, {row['ci_high']:.4f}] "
                        f"t1={row['type1']} t2={row['type2']} in_s_before={row['escaped_in_s_before']} "
                        f"cex={row['counterexamples']} guarded_starts={row['start_guarded']} "
                        f"{wall:.1f} s ({ran}/{len(todo)}, total {time.perf_counter() - t_all:.0f} s)")
    write_reports(out, rows, settings)
    log(f"done: {ran} cells in {time.perf_counter() - t_all:.0f} s; wrote {csv_path}, {out / 'compare.md'}, "
        f"{out / 'compare.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
