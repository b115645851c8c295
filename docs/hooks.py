"""MkDocs hooks of `make docs`: nothing stale, nothing loaded from the network.

- Every repository path the pages name in code (`` `planner/examples/paper.json` ``,
  `` `tests/utils/reference.py` ``, `` `service/api/routes/` ``) must exist, so that a
  moved or deleted file fails the build instead of leaving the reference stale (names
  of the API are checked the same way by mkdocstrings' cross-references).
- Every relative link of the repository's ``README.md`` (which is not part of the site)
  names a file that exists and, for a page of the site, a heading that it has.
- Every script, stylesheet, image and font a page loads must come from the site itself,
  so that the reference reads offline like the dashboard.

Each is a warning naming the page and what is wrong, so `mkdocs build --strict` fails
with all of them listed.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from markdown.extensions.toc import slugify  # type: ignore[import-untyped]
from mkdocs.plugins import get_plugin_logger

log = get_plugin_logger("skycast-docs")

ROOT = Path(__file__).resolve().parent.parent
# A code span that starts with one of the repository's top-level folders names a path.
_PATH = re.compile(r"`((?:planner|mavlink_bridge|service|tests|bench|deploy|docs)/[\w./-]*)`")
# Made by the test run, git-ignored: named on purpose, absent from a fresh clone.
GENERATED = frozenset({"tests/artifacts/"})

_LINK = re.compile(r"\]\(([^)\s]+)\)")
_HEADING = re.compile(r"^#{1,6}\s+(.+?)\s*$", re.MULTILINE)
_FENCE = re.compile(r"^```.*?^```", re.MULTILINE | re.DOTALL)

# What a browser fetches by itself: <script src>, <img src>, <link href> (stylesheets,
# icons, preloads) and url(...) / @import in styles.  Plain <a href> links are fine.
_LOADED = re.compile(
    r"""<(?:script|img|iframe|source)\b[^>]*\bsrc\s*=\s*["']?((?:https?:)?//[^"'\s>]+)"""
    r"""|<link\b[^>]*\bhref\s*=\s*["']?((?:https?:)?//[^"'\s>]+)"""
    r"""|url\(\s*["']?((?:https?:)?//[^"')\s]+)"""
    r"""|@import\s+["']((?:https?:)?//[^"']+)""",
    re.IGNORECASE,
)


def missing_paths(markdown: str, root: Path = ROOT) -> list[str]:
    """The repository paths named in ``markdown``'s code spans that do not exist."""
    named = set(_PATH.findall(markdown)) - GENERATED
    return sorted(p for p in named if not (root / p).exists())


def anchors(markdown: str) -> set[str]:
    """The ids MkDocs gives the headings of ``markdown`` (Python-Markdown's toc slugs)."""
    text = _FENCE.sub("", markdown)
    return {slugify(h.replace("`", ""), "-") for h in _HEADING.findall(text)}


def broken_links(markdown: str, root: Path = ROOT) -> list[str]:
    """The relative links of ``markdown`` (paths from ``root``) that lead nowhere."""
    broken = []
    for target in _LINK.findall(markdown):
        if "://" in target:
            continue
        path, _, anchor = target.partition("#")
        file = root / path
        lost_anchor = (
            bool(anchor)
            and file.suffix == ".md"
            and file.exists()
            and anchor not in anchors(file.read_text(encoding="utf-8"))
        )
        if not file.exists() or lost_anchor:
            broken.append(target)
    return broken


def external_loads(html: str) -> list[str]:
    """The addresses on other hosts that ``html`` makes a browser load."""
    return [next(g for g in m.groups() if g) for m in _LOADED.finditer(html)]


def on_pre_build(config: Any) -> None:
    broken = broken_links((ROOT / "README.md").read_text(encoding="utf-8"))
    for target in broken:
        log.warning(f"README.md links to {target}, which does not exist")


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    missing = missing_paths(markdown)
    for path in missing:
        log.warning(f"{page.file.src_uri} names {path}, which does not exist")
    return markdown


def on_post_page(output: str, page: Any, config: Any) -> str:
    loads = external_loads(output)
    for address in loads:
        log.warning(f"{page.file.src_uri} loads {address} from the network")
    return output
