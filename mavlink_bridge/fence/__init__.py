"""The geofence: a plan's airspace as MAVLink fence items, and its geometry.

:mod:`mavlink_bridge.fence.items` builds the fence items
(:func:`~mavlink_bridge.fence.items.build_fence`); :mod:`mavlink_bridge.fence.geometry`
answers whether a segment stays allowed (:class:`~mavlink_bridge.fence.geometry.FenceGeometry`,
the live flight's target check).

Why here: the fence builds on the mission encoding and the errors only; the mission
transfer (which uploads it), the link, the mock autopilot and the service build on it (a
live flight gets its target check from the service, as a plain callable).
"""
