"""Policy and mode names, importable without JAX (the command line lists them in --help)."""

EVADERS = ("random_walk", "static", "shortest_escape", "waypoints", "rvg_tour", "adversary")
PURSUERS = ("s_set", "static", "follow", "classic")
GEODESIC_MODES = ("field", "exact")
