"""The locked environment (issue 18): what `make test` runs is exactly requirements.lock."""

from __future__ import annotations

import os
import re
import tomllib
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements.lock"
RUNTIME_LOCK = ROOT / "deploy" / "runtime.lock"
_PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)(?:\[[^\]]*\])?==([^\s\\;]+)")


def _pins(path: Path) -> dict[str, tuple[str, frozenset[str]]]:
    """Name -> (version, hashes) of a lock that uv's ``pip compile --generate-hashes`` wrote."""
    pins: dict[str, tuple[str, frozenset[str]]] = {}
    name = ""
    for line in path.read_text().splitlines():
        if m := _PIN.match(line):
            name = canonicalize_name(m.group(1))
            assert name not in pins, f"{path.name}: {name} twice"
            pins[name] = (m.group(2), frozenset())
        elif (h := re.search(r"--hash=(sha256:[0-9a-f]{64})", line)) and name:
            version, hashes = pins[name]
            pins[name] = (version, hashes | {h.group(1)})
    return pins


@pytest.mark.skipif(
    os.environ.get("SKYCAST_UNLOCKED") == "1", reason="make test-latest runs unlocked on purpose"
)
def test_the_environment_holds_exactly_the_lock() -> None:
    locked = {name: version for name, (version, _) in _pins(LOCK).items()}
    installed = {
        canonicalize_name(d.metadata["Name"]): d.version for d in metadata.distributions()
    }
    installed.pop("skycast")  # the project itself, installed on top without dependencies
    installed.pop("pip")  # the venv's own installer
    assert installed == locked


def test_every_locked_package_is_pinned_with_hashes() -> None:
    for path in (LOCK, RUNTIME_LOCK):
        pins = _pins(path)
        assert pins, path
        for name, (_, hashes) in pins.items():
            assert hashes, f"{path.name}: {name} has no hash"


def test_the_image_lock_is_the_test_lock_cut_to_the_runtime() -> None:
    full, runtime = _pins(LOCK), _pins(RUNTIME_LOCK)
    assert set(runtime) <= set(full), set(runtime) - set(full)
    for name, (version, hashes) in runtime.items():
        assert (version, hashes) == full[name], name
    assert {"numpy", "cvxpy", "uvicorn", "psycopg", "setuptools"} <= set(runtime)
    assert not {"pytest", "mypy", "playwright"} & set(runtime)


def test_the_lock_satisfies_every_range_of_pyproject() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    pins = _pins(LOCK)
    wanted = list(project["dependencies"])
    for extra in ("dev", "plots", "dask", "postgres"):
        wanted += project["optional-dependencies"][extra]
    for text in wanted:
        req = Requirement(text)
        name = canonicalize_name(req.name)
        if name == "skycast":
            continue
        assert name in pins, f"{text}: not in the lock (run make lock)"
        assert req.specifier.contains(pins[name][0], prereleases=True), (text, pins[name][0])


def test_make_and_the_image_install_the_lock_then_the_project_without_dependencies() -> None:
    makefile = (ROOT / "Makefile").read_text()
    assert "--require-hashes --no-deps -r $(LOCK)" in makefile
    assert "--no-deps --no-build-isolation -e ." in makefile
    dockerfile = (ROOT / "deploy" / "Dockerfile").read_text()
    assert dockerfile.count("--require-hashes --no-deps -r /tmp/runtime.lock") == 2
    assert "pip install --no-cache-dir --no-deps /tmp/wheels/*.whl" in dockerfile
    # No other pip install in the image may take a version from the day of the build.
    installs = re.findall(r"pip (?:install|wheel)[^\n&]*", dockerfile)
    assert all("--no-deps" in line for line in installs), installs
