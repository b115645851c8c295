"""Several UAVs (issue 25): a fleet plans, decides online and flies together.

:mod:`planner.fleet.session` (:class:`~planner.fleet.session.FleetSessionConfig`, what a
fleet session fixes) is the online side's bottom; :mod:`planner.fleet.online`
(:func:`~planner.fleet.online.decide_fleet`) decides one slot for every UAV.
"""
