"""Policy names, importable without JAX (the command line lists them in --help)."""

EVADERS = ("random_walk", "static")
PURSUERS = ("s_set", "static", "follow", "classic")
