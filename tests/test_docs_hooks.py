"""The checks of `make docs` (docs/hooks.py) catch what they are there for.

`make docs` runs them on the real pages; here each is shown to fail on a stale path, a
broken README link or anchor, and a page that would load from the network, and to pass
on the repository as it is.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _load_hooks() -> ModuleType:
    spec = importlib.util.spec_from_file_location("docs_hooks", ROOT / "docs" / "hooks.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


hooks = _load_hooks()


def test_a_repository_path_that_does_not_exist_is_named(tmp_path: Path) -> None:
    (tmp_path / "planner").mkdir()
    (tmp_path / "planner" / "plan.py").write_text("")
    text = "see `planner/plan.py`, `planner/gone.py` and `tests/artifacts/` (made by the run)"
    assert hooks.missing_paths(text, tmp_path) == ["planner/gone.py"]


def test_the_pages_name_only_paths_that_exist() -> None:
    pages = sorted((ROOT / "docs").rglob("*.md"))
    assert len(pages) > 10
    for page in pages:
        assert hooks.missing_paths(page.read_text(encoding="utf-8")) == [], page


def test_a_readme_link_to_a_missing_file_or_heading_is_named(tmp_path: Path) -> None:
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "http.md").write_text("# The HTTP service\n\n## Routes and `codes`\n")
    text = (
        "[a](docs/http.md) [b](docs/http.md#routes-and-codes) [c](docs/http.md#nope) "
        "[d](docs/gone.md) [e](https://example.org/x.md)"
    )
    assert hooks.broken_links(text, tmp_path) == ["docs/http.md#nope", "docs/gone.md"]


def test_the_readme_links_lead_somewhere() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert "](docs/" in readme
    assert hooks.broken_links(readme) == []


@pytest.mark.parametrize(
    ("html", "loads"),
    [
        ('<script src="https://cdn.example/a.js"></script>', ["https://cdn.example/a.js"]),
        ("<link rel=stylesheet href=//fonts.example/c.css>", ["//fonts.example/c.css"]),
        ('<div style="background: url(\'http://x.example/i.png\')">', ["http://x.example/i.png"]),
        ('<img src="img/local.png"><a href="https://www.mkdocs.org/">MkDocs</a>', []),
    ],
)
def test_what_a_page_would_load_from_another_host_is_found(html: str, loads: list[str]) -> None:
    assert hooks.external_loads(html) == loads
