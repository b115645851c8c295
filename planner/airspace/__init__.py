"""The airspace: the operating boundary and no-fly zones, and every geometric question about them.

:mod:`planner.airspace.zones` parses the request's ``airspace`` into
:class:`~planner.airspace.zones.Airspace` and answers with numpy arrays
through :func:`~planner.airspace.zones.geometry` (segments allowed, clearance,
the visibility graph); :mod:`planner.airspace._kernels` compiles its hot tests.

Why here: a :class:`~planner.problem.Problem` *holds* an airspace, so the
airspace sits below the problem, beside the model core (it imports only
:mod:`planner.model`, :mod:`planner.errors`, :mod:`planner.strict` and
:mod:`planner._jit`).  The searches that honour an airspace live with their
search, above the problem: :mod:`planner.lattice.airspace` and
:mod:`planner.online.receding_airspace`.  Dependencies point one way.
"""
