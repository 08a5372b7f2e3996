"""API tokens: random, shown once, stored as a SHA-256.

A token is ``gpp_`` followed by 43 URL-safe characters from :func:`secrets.token_urlsafe` (256
random bits). Because it is random and long, a fast hash is the right one: a salted slow hash
(bcrypt, scrypt) protects *guessable* secrets such as passwords against dictionary attacks, and
nobody can enumerate 2²⁵⁶ tokens; SHA-256 also lets the server find a token by an indexed lookup
of its hash. The database therefore never holds a usable token, and a leaked backup grants nothing.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets

__all__ = ["PREFIX_LENGTH", "TOKEN_PREFIX", "constant_time_equal", "hash_token", "new_token", "token_prefix"]

#: Every token starts with this (secret scanners can recognise it).
TOKEN_PREFIX = "gpp_"
#: Characters of a token kept in clear to tell tokens apart in listings ("gpp_" + 8).
PREFIX_LENGTH = len(TOKEN_PREFIX) + 8
_TOKEN_BYTES = 32


def new_token() -> str:
    """A fresh random token, ``gpp_`` + 43 URL-safe characters."""
    return TOKEN_PREFIX + secrets.token_urlsafe(_TOKEN_BYTES)


def hash_token(token: str) -> str:
    """SHA-256 hex digest of the token's UTF-8 bytes (what the database stores)."""
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def token_prefix(token: str) -> str:
    """The first :data:`PREFIX_LENGTH` characters, shown in listings."""
    return token[:PREFIX_LENGTH]


def constant_time_equal(a: str, b: str) -> bool:
    """Compare two secrets (or their digests) in time independent of where they differ."""
    return hmac.compare_digest(a.encode("utf-8"), b.encode("utf-8"))
