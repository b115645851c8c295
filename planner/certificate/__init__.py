"""The certified upper bound: how far a plan can be from the best one.

:mod:`planner.certificate.bnb` (branch and bound of one slot's value over
cells), :mod:`planner.certificate.bounds` (the per-slot bound and the QoS
diagnosis), :mod:`planner.certificate.certify` (the path-coupled bound,
:func:`~planner.certificate.certify.certified_bound`) and their compiled
kernels (:mod:`planner.certificate._kernels`).

Why here: the bounds build on the model core, the airspace and the lattice's
search box; only the plan, the research extensions and the warm-up import
them.  Dependencies point one way.
"""
