"""`python -m app users add|token|tokens|revoke|list|disable`: accounts from the command line, on the configured database.

Why a command line as well as the admin page: the first admin can be made without the one-time link, and
lab scripts get their Bearer tokens here. The password is read from standard input when it is not a
terminal (``echo "$PW" | python -m app users add ana --role experimenter``), else asked twice, unechoed.
"""

from __future__ import annotations

import argparse
import getpass
import sys

from sqlalchemy import select

from app.auth import accounts
from app.auth.rights import ROLES
from app.db.migrate import upgrade_to_head
from app.db.models import Account, audit
from app.db.session import make_engine, make_sessionmaker
from app.settings import BadSetting, settings_from_env


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m app users", description="Station accounts (STATION_* "
                                     "settings name the database).")
    sub = parser.add_subparsers(dest="command", required=True)
    add = sub.add_parser("add", help="create an account (password from stdin when it is not a terminal)")
    add.add_argument("name")
    add.add_argument("--role", required=True, choices=ROLES)
    add.add_argument("--no-password", action="store_true", help="an account for scripts: API tokens only")
    token = sub.add_parser("token", help="print a new API token of the account")
    token.add_argument("name")
    sub.add_parser("list", help="the accounts, their roles and state")
    disable = sub.add_parser("disable", help="disable an account: no sign-in, its tokens stop working")
    disable.add_argument("name")
    tokens = sub.add_parser("tokens", help="the account's API tokens: id, created, last used, revoked")
    tokens.add_argument("name")
    revoke = sub.add_parser("revoke", help="revoke the account's API tokens (all, or one with --token ID)")
    revoke.add_argument("name")
    revoke.add_argument("--token", type=int, default=None, help="the token's id (from `users tokens`)")
    return parser


def _read_password() -> str:
    if not sys.stdin.isatty():
        return sys.stdin.readline().rstrip("\r\n")
    first = getpass.getpass("password: ")
    if getpass.getpass("again: ") != first:
        raise accounts.AccountError("the two passwords differ")
    return first


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        settings = settings_from_env()
    except BadSetting as exc:
        print(f"error: bad STATION_* setting: {exc}", file=sys.stderr)
        return 2
    upgrade_to_head(settings.db_url)
    engine = make_engine(settings.db_url)
    try:
        with make_sessionmaker(engine, site=settings.site)() as db:  # its audit rows name the site
            if args.command == "add":
                password = None if args.no_password else _read_password()
                row = accounts.create_account(db, name=args.name, role=args.role, password=password)
                audit(db, who="command line", action="create", table_name="accounts", row_id=row.id,
                      new_value=f"{row.name} ({row.role})")
                db.commit()
                print(f"created {row.name} ({row.role})")
            elif args.command == "token":
                row = accounts.find_account(db, args.name)
                if row.disabled:
                    raise accounts.AccountError(f"{row.name} is disabled")
                token = accounts.new_token(db, row)
                audit(db, who="command line", action="create", table_name="api_tokens", row_id=row.id,
                      new_value=row.name)
                db.commit()
                print(token)
            elif args.command == "list":
                for row in db.scalars(select(Account).order_by(Account.name)):
                    state = "disabled" if row.disabled else "active"
                    print(f"{row.name}\t{row.role}\t{state}\t{'password' if row.password_hash else 'tokens only'}")
            elif args.command == "tokens":
                row = accounts.find_account(db, args.name)
                for tok in accounts.tokens_of(db, row):
                    used = tok.last_used_at.isoformat(timespec="minutes") if tok.last_used_at else "never used"
                    state = "revoked" if tok.revoked else "active"
                    print(f"{tok.id}\t{tok.created_at.isoformat(timespec='seconds')}\t{used}\t{state}")
            elif args.command == "revoke":
                row = accounts.find_account(db, args.name)
                revoked = accounts.revoke_tokens(db, row, args.token)
                for token_id in revoked:
                    audit(db, who="command line", action="update", table_name="api_tokens", row_id=token_id,
                          field="revoked", old_value=False, new_value=True)
                db.commit()
                print(f"revoked {len(revoked)} token(s) of {row.name}" + (f": {', '.join(map(str, revoked))}"
                                                                          if revoked else ""))
            elif args.command == "disable":
                row = accounts.find_account(db, args.name)
                if not row.disabled:
                    audit(db, who="command line", action="update", table_name="accounts", row_id=row.id,
                          field="disabled", old_value=False, new_value=True)
                    accounts.set_disabled(db, row, True)
                    db.commit()
                print(f"disabled {row.name}")
    except accounts.AccountError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    finally:
        engine.dispose()
    return 0
