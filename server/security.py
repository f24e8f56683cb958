"""Admin password hashing (scrypt from hashlib) and generation."""

from __future__ import annotations

import base64
import hashlib
import hmac
import secrets

SCRYPT_N = 2**14
"""scrypt CPU/memory cost (16 MiB with r = 8)."""
SCRYPT_R = 8
SCRYPT_P = 1
SALT_BYTES = 16
GENERATED_PASSWORD_BYTES = 18
"""Random bytes of a generated admin password (24 URL-safe characters)."""


def hash_password(password: str) -> str:
    """``scrypt$N$r$p$salt$hash`` with a fresh random salt."""
    salt = secrets.token_bytes(SALT_BYTES)
    digest = hashlib.scrypt(password.encode(), salt=salt, n=SCRYPT_N, r=SCRYPT_R, p=SCRYPT_P, dklen=32)
    enc = base64.urlsafe_b64encode
    return f"scrypt${SCRYPT_N}${SCRYPT_R}${SCRYPT_P}${enc(salt).decode()}${enc(digest).decode()}"


def verify_password(password: str, stored: str) -> bool:
    """Whether ``password`` matches ``stored`` (constant-time comparison)."""
    try:
        algo, n, r, p, salt_b64, digest_b64 = stored.split("$")
    except ValueError:
        return False
    if algo != "scrypt":
        return False
    salt = base64.urlsafe_b64decode(salt_b64)
    expected = base64.urlsafe_b64decode(digest_b64)
    got = hashlib.scrypt(password.encode(), salt=salt, n=int(n), r=int(r), p=int(p), dklen=len(expected))
    return hmac.compare_digest(got, expected)


def generate_password() -> str:
    """A fresh random admin password."""
    return secrets.token_urlsafe(GENERATED_PASSWORD_BYTES)


def new_session_token() -> str:
    """An unguessable participant link token (192 bits)."""
    return secrets.token_urlsafe(24)
