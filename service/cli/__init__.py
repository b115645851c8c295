"""The ``skycast`` command line.

Each sub-command lives in its own module of this package and exposes
``register(subparsers)``; heavy imports happen inside the handlers so that
``skycast --help`` stays fast.  Exit codes are shared by every command:

=====  ==========================================================
code   meaning
=====  ==========================================================
0      success
1      unexpected internal error (reported in one line)
2      bad input: the message names the field
3      infeasible QoS: the message names slots, groups and the
       largest common minimum rate that would be feasible
4      a solver failed
5      a vehicle / MAVLink error (upload not verified, timeout, ...)
=====  ==========================================================
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_BAD_INPUT = 2
EXIT_INFEASIBLE = 3
EXIT_SOLVER = 4
EXIT_VEHICLE = 5

# Sub-command modules, in the order ``--help`` lists them.  A module that is
# not present (a feature not built yet) is skipped.
_COMMAND_MODULES = (
    "plan",
    "reproduce",
    "mission",
    "mock_autopilot",
    "serve",
    "db",
    "demo",
)


class CliError(Exception):
    """An error a command reports in one line with a given exit code."""

    def __init__(self, message: str, exit_code: int = EXIT_BAD_INPUT) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def write_output(text: str, output: str) -> None:
    """Write ``text`` to the file ``output`` without ever leaving it half-written.

    A regular file (or a new one) is written beside it and renamed over it.  Anything
    else that exists there -- ``/dev/null``, ``/dev/stdout``, a named pipe -- is written
    in place: renaming over it would replace the device with a regular file (as root,
    ``-o /dev/null`` once turned the machine's ``/dev/null`` into a file).
    """
    target = Path(output)
    try:
        if target.exists() and not target.is_file():
            with target.open("w", encoding="utf-8") as stream:
                stream.write(text)
            return
        tmp = target.with_name(target.name + ".tmp")
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(target)
    except OSError as exc:
        raise CliError(f"{output}: cannot write: {exc.strerror}", EXIT_BAD_INPUT) from exc


def package_version() -> str:
    """The installed skycast distribution's version (``pyproject.toml``)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("skycast")
    except PackageNotFoundError:  # running from a source tree that is not installed
        return "unknown (not installed)"


#: An option value that starts with a minus and holds a comma: a list of numbers such as
#: ``--user-speed -1,2``, ``--origin -33.86,151.21,20`` or ``--start -20,0``.  argparse
#: takes a token starting with ``-`` for an option unless it is one plain number.
_NEGATIVE_LIST = re.compile(r"^-\d[^,\s]*(,[^,\s]+)+$|^-\.\d[^,\s]*(,[^,\s]+)+$")


def glue_negative_values(argv: Sequence[str]) -> list[str]:
    """``["--user-speed", "-1,2"]`` -> ``["--user-speed=-1,2"]`` so argparse accepts it."""
    out: list[str] = []
    for token in argv:
        previous = out[-1] if out else ""
        if (
            _NEGATIVE_LIST.match(token)
            and previous.startswith("--")
            and "=" not in previous
            and len(previous) > 2
        ):
            out[-1] = f"{previous}={token}"
        else:
            out.append(token)
    return out


class _VersionAction(argparse.Action):
    """``--version``, read from the package metadata only when asked (issue 22: reading it
    costs every command's start 0.02-0.07 s)."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: Any) -> None:
        super().__init__(
            option_strings, dest, nargs=0, default=argparse.SUPPRESS, help="show the version"
        )

    def __call__(self, parser: argparse.ArgumentParser, *args: Any, **kwargs: Any) -> None:
        sys.stdout.write(f"skycast {package_version()}\n")
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="skycast",
        description="Plan, serve and fly NOMA multicast UAV trajectories.",
    )
    parser.add_argument("--version", action=_VersionAction)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in _COMMAND_MODULES:
        try:
            module = importlib.import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"{__name__}.{name}":
                continue
            raise
        module.register(sub)
    return parser


def _exit_code_for(exc: BaseException) -> int:
    """Map a package's own exceptions to the shared exit codes."""
    from planner.errors import Infeasible, InvalidProblem, PlannerError

    if isinstance(exc, CliError):
        return exc.exit_code
    if isinstance(exc, InvalidProblem):
        return EXIT_BAD_INPUT
    if isinstance(exc, Infeasible):
        return EXIT_INFEASIBLE
    if isinstance(exc, PlannerError):
        return EXIT_SOLVER
    from mavlink_bridge.errors import BridgeError

    if isinstance(exc, BridgeError):
        return EXIT_VEHICLE
    return EXIT_INTERNAL


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(glue_negative_values(sys.argv[1:] if argv is None else argv))
    try:
        code = args.handler(args)
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if os.environ.get("SKYCAST_DEBUG"):
            raise
        code = _exit_code_for(exc)
        text = " ".join(str(exc).split()) or type(exc).__name__
        prefix = "error" if code != EXIT_INTERNAL else f"internal error ({type(exc).__name__})"
        print(f"{prefix}: {text}", file=sys.stderr)
        return code
    return int(code or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
