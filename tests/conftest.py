"""Suite-wide hooks: which tests must share one pytest-xdist worker.

``make test PYTEST_ARGS="-n 4 --dist loadgroup"`` runs the suite on several workers (see
"The test suite" in docs/getting-started.md).  Tests are handed out one by one, except
those of an ``xdist_group``, which all run on one worker:

- ``ui``: the browser tests (``tests/service/ui/``) share one Chromium, one
  ``skycast serve`` and one loaded page (session-scoped fixtures); on one worker they
  start once, not once per worker.

A test marks itself ``@pytest.mark.xdist_group("name")`` when it must share a worker
with others for the same reason (an expensive session-scoped resource).  Without
``-n`` the marks do nothing.
"""

from __future__ import annotations

from pathlib import Path

import pytest

_UI = Path(__file__).resolve().parent / "service" / "ui"


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.path.is_relative_to(_UI) and item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group("ui"))
