"""``swarm admin``: the accounts of a control plane with ``accounts`` enabled, edited in its
database directly (so the first admin can be made before any server runs).

    swarm admin add-user ana --role member        # prints ana's token, once
    swarm admin users                              # name, role, created, revoked
    swarm admin revoke ana                         # her token stops working at once
    swarm admin new-token ana                      # a new token (and the account restored)
    swarm admin delete-user ana                    # her runs keep her name as owner

The database is ``--database-url``, else ``SWARM_DATABASE_URL``, else SQLite in
``--data-dir`` (default ``runs``): the one ``swarm serve`` would open.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from services.cli.registry import UsageError, command

ACTIONS = ("add-user", "users", "revoke", "new-token", "delete-user")


def _admin_arguments(p: argparse.ArgumentParser) -> None:
    from services.control.accounts import ROLES

    p.add_argument("action", choices=ACTIONS, help="what to do")
    p.add_argument("name", nargs="?", help="the account (all but 'users')")
    p.add_argument("--role", choices=ROLES, default="member", help="add-user: its role")
    p.add_argument("--data-dir", type=Path, metavar="DIR", help="runs folder (default runs)")
    p.add_argument(
        "--database-url", metavar="URL", help="the server's database (default DIR/swarm.db)"
    )


def _store(args: argparse.Namespace) -> Any:
    from services.cli.serve import settings_from
    from services.control.store import Store

    given = argparse.Namespace(
        host=None,
        port=None,
        ray_address=None,
        token=None,
        accounts=None,
        data_dir=args.data_dir,
        database_url=args.database_url,
    )
    return Store(settings_from(given).database)


@command("admin", help="manage the accounts of a control plane", add_arguments=_admin_arguments)
def admin(args: argparse.Namespace) -> int:
    """Add, list, revoke, re-key or delete the accounts in the server's database."""
    from services.control.accounts import create_user, rotate_token
    from services.control.store import DatabaseError

    if args.action != "users" and not args.name:
        raise UsageError("name", f"{args.action} needs the account's name")
    try:
        store = _store(args)
    except DatabaseError as exc:
        print(f"swarm admin: {exc}", file=sys.stderr)
        return 1
    try:
        if args.action == "users":
            for u in store.users():
                revoked = (
                    time.strftime("%Y-%m-%d %H:%M", time.gmtime(u.revoked_at))
                    if u.revoked_at
                    else "-"
                )
                created = time.strftime("%Y-%m-%d %H:%M", time.gmtime(u.created_at))
                print(f"{u.name:24s} {u.role:7s} created {created}  revoked {revoked}")
            return 0
        if args.action == "add-user":
            try:
                _, token = create_user(store, args.name, args.role)
            except ValueError as exc:
                raise UsageError("name", str(exc)) from None
            print(token)
            print(
                f"account {args.name!r} ({args.role}) made: keep its token, it is not stored",
                file=sys.stderr,
            )
            return 0
        user = store.user_named(args.name)
        if user is None:
            raise UsageError("name", f"no account named {args.name!r}")
        if args.action == "revoke":
            store.update_user(user.id, revoked_at=time.time())
        elif args.action == "new-token":
            print(rotate_token(store, user))
        else:
            store.delete_user(user.id)
        return 0
    finally:
        store.close()
