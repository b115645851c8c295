"""Suite-wide hooks: which tests must share one pytest-xdist worker.

``make test`` runs the suite on several workers (``-n 4 --dist loadgroup``, the Makefile; see
"The test suite" in docs/getting-started.md).  Tests are handed out one by one, except
those of an ``xdist_group``, which all run on one worker:

- ``ui``: the browser tests (``tests/service/ui/``) share one Chromium, one
  ``skycast serve`` and one loaded page (session-scoped fixtures); on one worker they
  start once, not once per worker.

Schemathesis (``tests/service/test_schemathesis.py``) names each operation's item
``test…[GET /path]`` but, on pytest 9, leaves its node id without the operation, so all 30
share one id; xdist's ``loadgroup`` scheduler keys its queue by node id and ran one of
them.  The operation is put into the node id here, and a collection in which two items
still share an id is refused, so that such a collapse cannot pass unseen again.

A test marks itself ``@pytest.mark.xdist_group("name")`` when it must share a worker
with others for the same reason (an expensive session-scoped resource).  Without
``-n`` the marks do nothing.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest
from _pytest.nodeid import NodeId

_UI = Path(__file__).resolve().parent / "service" / "ui"


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        label = getattr(item, "operation_label", None)
        if isinstance(label, str) and not item.nodeid.endswith("]"):
            # pytest's structured id is private, and so is the attribute schemathesis sets.
            item._id = NodeId.parse(f"{item.nodeid}[{label}]")
        if item.path.is_relative_to(_UI) and item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group("ui"))
    shared = sorted(nodeid for nodeid, n in Counter(i.nodeid for i in items).items() if n > 1)
    if shared:
        raise pytest.UsageError(f"tests share a node id (xdist would run one of each): {shared}")
