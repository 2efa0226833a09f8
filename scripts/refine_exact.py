"""Why whole-run escapes grow as Δt shrinks (README, "pe-jax verify spike"): the first 1000 guarded
trajectories of spike, adversary vs the guarded pursuer at Vp/Ve = 1.5, run at Δt/4 in field mode, and
each escape rerun with exact geodesics (the same start and noise). Measured: 15 escapes, 0 in exact mode."""

import numpy as np, time
from sims.maps import resolve_map
from precompute.build import cached_geometry
from pe_jax.simulate import cached_tensors, run
from sims import verify as V
geom = cached_geometry(resolve_map("spike"))
plan = V.VerifyPlan(ratios=(1.5,), evaders=("adversary",), n=1000)
spec = plan.spec(1.5, "adversary")
vs = V.refined(spec, 4)
tensors, _ = cached_tensors(geom, 1.5, 1.0)
t0 = time.perf_counter()
res = run(geom, tensors, vs, hi=1000)
idx = np.flatnonzero(res["escaped"])
print("field dt/4:", len(idx), "escapes", idx.tolist(), "causes", res["first_s_empty_cause"][idx].tolist(), f"{time.perf_counter()-t0:.0f}s", flush=True)
ex = vs.replace(geodesic="exact")
t0 = time.perf_counter()
out = [run(geom, tensors, ex, lo=int(i), hi=int(i) + 1) for i in idx]
esc = [bool(o["escaped"][0]) for o in out]
print("exact dt/4 rerun of those:", sum(esc), "still escape", [o["first_s_empty_cause"][0] for o in out], f"{time.perf_counter()-t0:.0f}s")
