"""Tokens and roles: each role may do what the one before it may, and more.

viewer reads; submitter also submits jobs that do not move the rig; operator also moves it (and holds
leases, clears faults, confirms motions); admin also manages tokens and reads the audit. Every valid
token may e-stop. A token is 32 random bytes shown once; the store keeps its SHA-256 only (a random
secret of that length needs no slow hash: there is no dictionary to try).
"""

from __future__ import annotations

import hashlib
import secrets
from typing import NamedTuple

from sqlalchemy import select
from sqlalchemy.orm import Session

from rig.service.store import Token, utcnow

ROLES = ("viewer", "submitter", "operator", "admin")
TOKEN_PREFIX = "rig_"


class TokenError(ValueError):
    """A token command that cannot be done (one line)."""


def rank(role: str) -> int:
    return ROLES.index(role)


def allows(role: str, needed: str) -> bool:
    return rank(role) >= rank(needed)


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8", "surrogateescape")).hexdigest()


def add_token(session: Session, name: str, role: str) -> str:
    """A new token for NAME with ROLE; returns the token (the only time it is seen)."""
    if role not in ROLES:
        raise TokenError(f"--role: one of {', '.join(ROLES)} (got {role!r})")
    name = name.strip()
    if not name or len(name) > 100 or any(c.isspace() for c in name):
        raise TokenError(f"token name {name!r}: 1 to 100 characters, no spaces")
    if session.scalar(select(Token).where(Token.name == name)) is not None:
        raise TokenError(f"token name {name!r}: exists already (revoke it first, or choose another name)")
    token = TOKEN_PREFIX + secrets.token_urlsafe(32)
    session.add(Token(name=name, role=role, token_hash=hash_token(token)))
    session.commit()
    return token


def revoke_token(session: Session, name: str) -> None:
    row = session.scalar(select(Token).where(Token.name == name))
    if row is None:
        raise TokenError(f"token name {name!r}: no such token")
    if row.revoked_at is None:
        row.revoked_at = utcnow()
    # the name is freed for a new token; the row stays for the audit's sake under a retired name
    row.name = f"{name}~revoked-{row.id}"
    session.commit()


def list_tokens(session: Session) -> list[Token]:
    return list(session.scalars(select(Token).order_by(Token.id)))


class Holder(NamedTuple):
    name: str
    role: str


def token_for(session: Session, presented: str) -> Holder | None:
    """Who holds the live token a request presented, or None (unknown or revoked). Two columns, not the
    row as an object: this read is on every request's path, an e-stop's first (0.05 ms, not 0.35 ms)."""
    if not presented or len(presented) > 200:
        return None
    row = session.execute(select(Token.name, Token.role, Token.revoked_at)
                          .where(Token.token_hash == hash_token(presented))).first()
    if row is None or row.revoked_at is not None:
        return None
    return Holder(row.name, row.role)


def live_tokens(session: Session) -> dict[str, Holder]:
    """Every token not revoked, by its hash (rig.service.reads.CheckedTokens drops the others)."""
    rows = session.execute(select(Token.token_hash, Token.name, Token.role).where(Token.revoked_at.is_(None)))
    return {row.token_hash: Holder(row.name, row.role) for row in rows}
