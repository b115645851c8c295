"""``skycast db current | upgrade [REVISION] | downgrade REVISION``: the database's schema.

The database is the service's own (``SKYCAST_DATABASE_URL``, as ``skycast serve`` reads
it).  ``current`` prints where it stands (``empty``, ``unversioned``: written before
migrations, ``at REV (head)``, ``at REV, behind head HEAD``); ``upgrade`` brings it to
head (an unversioned database is stamped as the baseline first); ``downgrade`` runs the
revisions' own downgrades, and a revision whose downgrade would lose data refuses
(exit 2).  Every change is one transaction under a lock.
"""

from __future__ import annotations

import argparse
from typing import Any

from service.cli import EXIT_BAD_INPUT, CliError


def register(subparsers: Any) -> None:
    """Add the ``db`` sub-command and its actions."""
    p = subparsers.add_parser("db", help="the database's schema: current, upgrade, downgrade")
    actions = p.add_subparsers(dest="db_action", required=True, metavar="ACTION")
    current = actions.add_parser("current", help="print the database's schema revision")
    current.set_defaults(handler=_current)
    up = actions.add_parser("upgrade", help="upgrade the database to this release's schema")
    up.add_argument("revision", nargs="?", default="head", help="target (default: head)")
    up.set_defaults(handler=_upgrade)
    down = actions.add_parser("downgrade", help="take the database back to REVISION")
    down.add_argument("revision", help="target revision, e.g. 0001_baseline")
    down.set_defaults(handler=_downgrade)


def _engine() -> Any:
    from service.db import make_engine
    from service.settings import SettingsProblem, check_settings, load_settings

    try:
        settings = load_settings()
        check_settings(settings)
    except SettingsProblem as exc:
        raise CliError(str(exc), EXIT_BAD_INPUT) from exc
    return make_engine(settings.database_url, sqlite_synchronous=settings.sqlite_synchronous)


def _run(action: Any) -> int:
    from alembic.util import CommandError

    from service.db.schema import SchemaError, where

    engine = _engine()
    try:
        print(f"skycast: database {where(engine)}", flush=True)
        action(engine)
    except SchemaError as exc:
        raise CliError(str(exc), EXIT_BAD_INPUT) from exc
    except CommandError as exc:  # an unknown revision name
        raise CliError(f"revision: {exc}", EXIT_BAD_INPUT) from exc
    finally:
        engine.dispose()
    return 0


def _current(_args: argparse.Namespace) -> int:
    from service.db.schema import schema_state

    return _run(lambda engine: print(schema_state(engine).describe()))


def _upgrade(args: argparse.Namespace) -> int:
    from service.db.schema import upgrade

    def step(engine: Any) -> None:
        before, after = upgrade(engine, args.revision)
        print(f"was {before.describe()}\nnow {after.describe()}")

    return _run(step)


def _downgrade(args: argparse.Namespace) -> int:
    from service.db.schema import downgrade

    def step(engine: Any) -> None:
        before, after = downgrade(engine, args.revision)
        print(f"was {before.describe()}\nnow {after.describe()}")

    return _run(step)
