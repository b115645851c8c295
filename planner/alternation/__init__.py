"""The alternating optimisation: power step, trajectory step, repeat (``paper`` and ``asm``).

:mod:`planner.alternation.alternate` runs the loop
(:func:`~planner.alternation.alternate.alternate`) with the paper's steps
(:mod:`planner.paper`) or the exact ones: the closed-form power
(:mod:`planner.power`) and the SOCP trajectory step
(:mod:`planner.alternation._socp`, with the worst-user pruning of
:mod:`planner.alternation._worst_users` and the energy rows of
:mod:`planner.alternation._energy_cone`).

Why here: the loop builds on the paper's steps and on the model core, and
nothing below it builds on the loop; the plan (:mod:`planner.plan`) and the
altitude plan (:mod:`planner.research.altitude_plan`) call it from above.
"""
