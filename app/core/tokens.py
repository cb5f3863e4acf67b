"""Named bearer tokens: one per person or device, so the audit log knows who commanded.

The file (``MANDIBLE_TOKENS_FILE`` / ``--tokens-file``) has one ``<name> <token>`` pair per
line; blank lines and lines starting with ``#`` are ignored. Names are 1-32 characters of
letters, digits, ``_ . -``; tokens at least 16 characters without spaces. A request with a named
token is audit-logged as that name (with its ``X-Client`` label after a slash), so a label alone
can no longer claim to be someone else. The service's main token stays valid beside them.
"""

from __future__ import annotations

import re
from pathlib import Path

from app.errors import AppError

_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,32}$")
MIN_TOKEN_LENGTH = 16


class TokenFileError(AppError, ValueError):
    """The tokens file is unreadable or malformed (the message names the line)."""


def load_named_tokens(path: Path) -> dict[str, str]:
    """Token -> name from ``path``.

    Raises:
        TokenFileError: unreadable file, a malformed line, a short token, or a name or token
            given twice.
    """
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise TokenFileError(f"cannot read tokens file {path}: {exc}") from exc
    tokens: dict[str, str] = {}
    names: set[str] = set()
    for n, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        where = f"{path}:{n}"
        if len(parts) != 2:
            raise TokenFileError(f"{where}: expected '<name> <token>', got {len(parts)} fields")
        name, token = parts
        if not _NAME.match(name):
            raise TokenFileError(f"{where}: name {name!r} must be 1-32 of A-Z a-z 0-9 _ . -")
        if len(token) < MIN_TOKEN_LENGTH:
            raise TokenFileError(f"{where}: the token of {name!r} is shorter than "
                                 f"{MIN_TOKEN_LENGTH} characters")
        if name in names:
            raise TokenFileError(f"{where}: name {name!r} given twice")
        if token in tokens:
            raise TokenFileError(f"{where}: {name!r} reuses the token of {tokens[token]!r}")
        names.add(name)
        tokens[token] = name
    return tokens
