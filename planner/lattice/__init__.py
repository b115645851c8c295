"""The global search: a dynamic programme over a lattice, then tube refinement.

:mod:`planner.lattice.grid` (the lattice, its stages and slot values, the disk
dilation) is the family's bottom; :mod:`planner.lattice.airspace` (the DP and
the tube with no-fly zones) builds on it; :mod:`planner.lattice.search`
(:func:`~planner.lattice.search.lattice_search`,
:func:`~planner.lattice.search.tube_refine`) dispatches to the airspace
variant when a problem has one.  :mod:`planner.lattice.dilation` and
:mod:`planner.lattice._kernels` are the compiled dilations and DPs.

Why here: the lattice builds on the model core and the airspace only; the
certificate, the online receding horizon, the research extensions and the
plan build on it.  Dependencies point one way, inside the family too.
"""
