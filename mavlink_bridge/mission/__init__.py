"""The mission transfer: the sans-IO protocol, its verification, the exports and the timeline.

:mod:`mavlink_bridge.mission.protocol` is the state machine (ground and
vehicle side), :mod:`mavlink_bridge.mission.verify` compares what was read
back, :mod:`mavlink_bridge.mission.exports` writes QGroundControl ``.plan``
and WPL files, :mod:`mavlink_bridge.mission.timeline` times the breaking
points.

Why here: the transfer builds on the codec, the mission encoding
(:mod:`mavlink_bridge.encoding`) and the fence items; the link, the mock
autopilot and the API drive it from above.  Dependencies point one way.
"""
