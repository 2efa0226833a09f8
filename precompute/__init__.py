"""Offline geometry of the thesis (shapely, networkx, numpy; float64). Never imports JAX.

Entry points: :func:`precompute.mapio.load_map` (a map file → MapSpec),
:func:`precompute.build.build_geometry` (the partition, graphs and geodesics),
:func:`precompute.omega.compute_omega` (Ω-borders), :func:`precompute.tensors.build_tensors` (the
MapTensors of :mod:`precompute.maptensors` that the kernel reads). Importing the package imports none
of its modules, so that the kernel can import the light ones (errors, tolerances, maptensors) alone.
"""
