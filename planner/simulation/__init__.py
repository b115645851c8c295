"""Simulated users: mobility models and the online-versus-offline comparison.

:mod:`planner.simulation.mobility` realises user tracks;
:mod:`planner.simulation.simulate` (:func:`planner.simulate`) flies them online
and plans them offline.

Why here: the simulation calls both the plan and the online decisions, so it
sits above them both, at the top of the planner with the warm-up.
"""
