"""How a flight's view and snapshot are laid out in the database: what grows, in rows.

A flight's view (``GET .../flight``) and its controller's snapshot (what a restart
resumes from) both grow with the flight: one target per slot, one decision per slot, and
events.  Stored whole on every event, a long flight's record would cost the square of its
length.  So they are split:

* **per-slot rows** (``flight_slots``, one row per ``(flight, slot)``): the view's target
  row (``target``), the snapshot's target record (``record``) and the snapshot's decision
  (``decision``), each a JSON document stored as the flight gave it.  A save rewrites only
  the slots whose documents changed.
* **event rows** (``flight_events``, appended, numbered by ``seq``): the events of the
  view's sliding window, each stored once, when it first appears.
* **the small rest** (``flights.view`` / ``flights.snapshot``): every other key, as it
  came, with a *marker* in place of each split key: ``None`` for a per-slot collection
  ("read from ``flight_slots``"), an integer ``n`` for an event window ("the last ``n``
  event rows").  A key is split only when it reads back exactly (targets sorted by slot,
  decisions keyed by slot numbers, an event window that is the tail of the stored
  events); anything else stays in the rest as it came.

Keys a view or snapshot gains later (vehicle limits, flown rates, fence state, ...) go to
the rest, or, when they are per-slot fields of a target row, into that row's JSON: no
schema change.  Only a new *growing* collection would need a new split key here.

This module is pure (no database): :mod:`service.db.flights` and the migration that
converted 0.1.0's whole blobs (``0005_store_flight_rows``) both use it.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "SLOT_COLUMNS",
    "Split",
    "event_overlap",
    "events_needed",
    "join",
    "partial",
    "row_columns",
    "split",
    "split_events",
]

#: The per-slot documents: flight_slots column -> (document, key in it).
SLOT_COLUMNS: dict[str, tuple[str, str]] = {
    "target": ("view", "targets"),
    "record": ("snapshot", "targets"),
    "decision": ("snapshot", "decisions"),
}
VIEW_EVENTS = "events"
SNAPSHOT_HISTORY = "history"


@dataclass
class Split:
    """A view and snapshot split: the small rest and the per-slot documents.

    ``cols``: for each slot column these documents cover, slot -> document.  ``full``:
    every slot of each covered collection is in ``cols``; else only the last ones
    (``recent``), the earlier ones taken to be as stored (``counts``: how many the
    collections hold in all).
    """

    view: dict[str, Any]
    snapshot: dict[str, Any] | None
    cols: dict[str, dict[int, Any]] = field(default_factory=dict)
    full: bool = True
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def slots(self) -> dict[int, dict[str, Any]]:
        """slot -> column -> document (what a new flight's rows are made from)."""
        out: dict[int, dict[str, Any]] = {}
        for column, docs in self.cols.items():
            for slot, doc in docs.items():
                out.setdefault(slot, {})[column] = doc
        return dict(sorted(out.items()))


def _increasing(slots: list[Any]) -> bool:
    return all(type(n) is int for n in slots) and all(a < b for a, b in itertools.pairwise(slots))


def _slot_rows(value: Any, recent: int | None) -> dict[int, Any] | None:
    """Rows with strictly increasing integer ``slot`` (else None: kept whole); with
    ``recent``, only the last ``recent`` (and the one before, for the order)."""
    if not isinstance(value, list):
        return None
    rows = value if recent is None else value[max(len(value) - recent - 1, 0) :]
    if not all(type(r) is dict for r in rows):
        return None
    slots = [r.get("slot") for r in rows]
    if not _increasing(slots):
        return None
    out = dict(zip(slots, rows, strict=True))
    if recent is not None and len(rows) > recent:
        del out[slots[0]]
    return out


def _decisions(value: Any, recent: int | None) -> dict[int, Any] | None:
    """A dict keyed by ``str(slot)`` in increasing slot order (else None: kept whole)."""
    if not isinstance(value, dict):
        return None
    if recent is None:
        items = list(value.items())
    else:
        items = list(itertools.islice(reversed(value.items()), recent + 1))[::-1]
    if not all(type(k) is str and k.isdigit() and str(int(k)) == k for k, _ in items):
        return None
    slots = [int(k) for k, _ in items]
    if not _increasing(slots):
        return None
    out = dict(zip(slots, (d for _, d in items), strict=True))
    if recent is not None and len(items) > recent:
        del out[slots[0]]
    return out


def split(
    view: dict[str, Any], snapshot: dict[str, Any] | None, recent: int | None = None
) -> Split:
    """The per-slot documents of ``view`` / ``snapshot`` and the rest with their markers.

    ``recent``: take only the last ``recent`` documents of each collection (a writer
    that stored the earlier ones and knows they do not change).  The event windows
    are left as they are: :func:`split_events` replaces them once the stored events
    are known.
    """
    docs: dict[str, dict[str, Any] | None] = {
        "view": dict(view),
        "snapshot": dict(snapshot) if snapshot is not None else None,
    }
    cols: dict[str, dict[int, Any]] = {}
    counts: dict[str, int] = {}
    for column, (doc_name, key) in SLOT_COLUMNS.items():
        doc = docs[doc_name]
        if doc is None or key not in doc:
            continue
        value = doc[key]
        rows = _decisions(value, recent) if column == "decision" else _slot_rows(value, recent)
        if rows is None:
            continue  # kept whole in the rest
        doc[key] = None
        cols[column] = rows
        counts[column] = len(value)
    view_rest = docs["view"]
    assert view_rest is not None
    return Split(view_rest, docs["snapshot"], cols, recent is None, counts)


def row_columns(view: dict[str, Any], snapshot: dict[str, Any] | None) -> set[str]:
    """The slot columns a stored rest reads from ``flight_slots`` (its ``None`` markers)."""
    docs = {"view": view, "snapshot": snapshot}
    out = set()
    for column, (doc_name, key) in SLOT_COLUMNS.items():
        doc = docs[doc_name]
        if doc is not None and key in doc and doc[key] is None:
            out.add(column)
    return out


def partial(
    view: dict[str, Any], snapshot: dict[str, Any] | None, cols: dict[str, dict[int, Any]]
) -> Split:
    """A save of some slots only: ``view`` / ``snapshot`` already carry ``None`` in place of
    their slot collections, and ``cols`` (column -> slot -> document) holds the documents of
    the slots that changed; the others are as stored.  Like :func:`split`'s output, the
    event windows are left to :func:`split_events`.
    """
    columns = row_columns(view, snapshot)
    return Split(
        dict(view),
        dict(snapshot) if snapshot is not None else None,
        {c: dict(cols.get(c, {})) for c in columns},
        full=False,
    )


def event_overlap(stored_tail: list[str], window: list[str]) -> int:
    """How many of ``window``'s first event keys are the last of ``stored_tail``.

    ``window`` is the view's sliding window of the flight's events and ``stored_tail``
    the keys of the last events stored: the events of ``window`` after the overlap are
    new.  0 when none overlap (all of ``window`` is new).
    """
    for k in range(min(len(stored_tail), len(window)), 0, -1):
        if stored_tail[len(stored_tail) - k :] == window[:k]:
            return k
    return 0


def split_events(parts: Split, stored_keys: list[str], key: Any) -> list[dict[str, Any]]:
    """Replace the event windows of ``parts`` by markers; the events to append.

    ``stored_keys`` is the keys of the last stored events (oldest first, at least as
    many as a window holds when there are that many); ``key(event)`` an event's
    identity.  The view's window becomes ``len(window)`` when it is a list; the
    snapshot's history too when, after the append, it equals the view's window (else
    it stays whole).
    """
    window = parts.view.get(VIEW_EVENTS)
    if not isinstance(window, list) or not all(isinstance(e, dict) for e in window):
        return []
    window_keys = [key(e) for e in window]
    new = window[event_overlap(stored_keys, window_keys) :]
    parts.view[VIEW_EVENTS] = len(window)
    snapshot = parts.snapshot
    if snapshot is not None and isinstance(snapshot.get(SNAPSHOT_HISTORY), list):
        history = snapshot[SNAPSHOT_HISTORY]
        if history == window:
            snapshot[SNAPSHOT_HISTORY] = len(window)
    return list(new)


def events_needed(view: dict[str, Any], snapshot: dict[str, Any] | None) -> int:
    """How many of the last stored events the markers of a stored rest read."""
    markers = [view.get(VIEW_EVENTS)]
    if snapshot is not None:
        markers.append(snapshot.get(SNAPSHOT_HISTORY))
    return max((c for c in markers if isinstance(c, int) and not isinstance(c, bool)), default=0)


def _is_count(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def join(
    view: dict[str, Any],
    snapshot: dict[str, Any] | None,
    slots: dict[int, dict[str, Any]],
    events: list[dict[str, Any]],
) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """The view and snapshot a stored rest, its slot rows and its last events stand for.

    ``slots``: slot -> column -> document (columns absent or None where not stored);
    ``events``: the last stored events, oldest first (:func:`events_needed` of them).
    """
    docs: dict[str, dict[str, Any] | None] = {
        "view": dict(view),
        "snapshot": dict(snapshot) if snapshot is not None else None,
    }
    ordered = sorted(slots)
    for column, (doc_name, key) in SLOT_COLUMNS.items():
        doc = docs[doc_name]
        if doc is None or key not in doc or doc[key] is not None:
            continue
        present = [(n, slots[n][column]) for n in ordered if slots[n].get(column) is not None]
        doc[key] = (
            {str(n): d for n, d in present} if column == "decision" else [d for _, d in present]
        )
    for doc_name, key in (("view", VIEW_EVENTS), ("snapshot", SNAPSHOT_HISTORY)):
        doc = docs[doc_name]
        if doc is not None and _is_count(doc.get(key)):
            n = doc[key]
            doc[key] = list(events[max(len(events) - n, 0) :]) if n else []
    joined_view = docs["view"]
    assert joined_view is not None
    return joined_view, docs["snapshot"]
