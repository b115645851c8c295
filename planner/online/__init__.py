"""Online mode (Section IV-B): one slot decided at a time, with users as they are now.

:mod:`planner.online.config` (:class:`~planner.online.config.OnlineConfig`,
what a session fixes) is the family's bottom; :mod:`planner.online.slot_search`
(the one-slot search), :mod:`planner.online.receding` and
:mod:`planner.online.receding_airspace` (the receding horizon) build on it;
:mod:`planner.online.decision` (:func:`~planner.online.decision.decide`,
:class:`~planner.online.decision.OnlinePlanner`) is its top.

Why here: online decisions build on the model core, the airspace and the
lattice; the plan (its greedy start), the simulation and the warm-up build on
them.  Dependencies point one way, inside the family too.
"""
