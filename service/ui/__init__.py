"""The dashboard's browser files (package data); :mod:`service.api.routes.ui` serves them.

The page is a client of the public API only.  Its one third-party library,
plotly.js, is not in this folder: it is served from the pinned ``plotly``
PyPI package's own data (``plotly/package_data/plotly.min.js``).
"""

from __future__ import annotations

from pathlib import Path

STATIC_DIR = Path(__file__).resolve().parent / "static"
