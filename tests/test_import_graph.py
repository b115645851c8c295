"""No import cycles anywhere in the three packages, not even through a function-level import.

``make lint`` runs import-linter's contracts (pyproject.toml: the layers and
``acyclic_siblings``).  Those look at siblings; a cycle through a package's own
``__init__`` (a child importing a name its package re-exports, while the
package imports the child) is between a parent and its child, and no contract
type covers it.  This test closes that gap on the same graph (grimp, which
import-linter builds on): for every import ``a -> b`` there is no chain of
imports back from ``b`` to ``a``.  grimp reads every import statement of a
module, those inside functions and under ``TYPE_CHECKING`` as well.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import grimp
import pytest

PACKAGES = ("planner", "mavlink_bridge", "service")


def cycles(*packages: str) -> list[list[str]]:
    """One chain ``[a, b, ..., a]`` for every import ``a -> b`` that some chain leads back from."""
    graph = grimp.build_graph(*packages, cache_dir=None)
    found = []
    for importer in sorted(graph.modules):
        for imported in sorted(graph.find_modules_directly_imported_by(importer)):
            back = graph.find_shortest_chain(importer=imported, imported=importer)
            if back is not None:
                found.append([importer, *back])
    return found


def test_the_three_packages_have_no_import_cycle() -> None:
    assert cycles(*PACKAGES) == []


def test_the_kernel_decorator_is_a_leaf() -> None:
    """Every kernel module imports ``planner._jit``; it imports nothing of the planner back."""
    graph = grimp.build_graph("planner", cache_dir=None)
    assert graph.find_modules_directly_imported_by("planner._jit") == set()
    assert "planner._jit" in graph.find_modules_directly_imported_by("planner.lattice._kernels")


def test_a_cycle_through_a_function_level_import_or_an_init_is_found(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The check itself: a deferred import and a re-exporting ``__init__`` both close cycles."""
    files = {
        "cyclepkg/__init__.py": "from cyclepkg.sub.child import VALUE\n",
        "cyclepkg/base.py": "def late():\n    from cyclepkg import top\n    return top\n",
        "cyclepkg/top.py": "from cyclepkg import base\n",
        "cyclepkg/sub/__init__.py": "",
        "cyclepkg/sub/child.py": "VALUE = 1\n\ndef f():\n    from cyclepkg import VALUE\n",
    }
    for name, text in files.items():
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))
    monkeypatch.syspath_prepend(str(tmp_path))
    found = {tuple(chain) for chain in cycles("cyclepkg")}
    assert ("cyclepkg.base", "cyclepkg.top", "cyclepkg.base") in found
    assert ("cyclepkg.top", "cyclepkg.base", "cyclepkg.top") in found
    assert ("cyclepkg", "cyclepkg.sub.child", "cyclepkg") in found
    assert ("cyclepkg.sub.child", "cyclepkg", "cyclepkg.sub.child") in found
    assert len(found) == 4
