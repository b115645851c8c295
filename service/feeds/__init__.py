"""Position feeds: one pure adapter per convention, each from a message to a :class:`Fix`
or a :class:`Rejected` naming the key, and the wall clock of a session (a state machine
with the clock passed in).  The transports (HTTP routes, the MQTT listener) and the
storage live above and beside this package (:mod:`service.api`, :mod:`service.db`)."""

from service.feeds import osmand, owntracks, skycast, traccar
from service.feeds.record import Fix, Rejected, unix_time

__all__ = ["Fix", "Rejected", "osmand", "owntracks", "skycast", "traccar", "unix_time"]
