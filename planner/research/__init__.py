"""The research extensions beyond the paper (issue 12): an energy budget, an altitude profile.

:mod:`planner.research.budget` plans under ``uav.energy_budget_j`` and
:mod:`planner.research.altitude_plan` chooses the altitude per slot (refined past
its grid by :mod:`planner.research._altitude_refine`, issue 26).  Their
models, the propulsion (:mod:`planner.energy`) and the altitude range
(:mod:`planner.altitude`), stay in the model core: a problem holds them and
every evaluation reports the energy, so they sit below the problem.

Why here: these planners compose the lattice, the alternation and the
certificate; only the plan (:mod:`planner.plan`) calls them.
"""
