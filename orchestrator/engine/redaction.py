"""The one redaction of credentials: every URI the tool prints, logs or tags goes through
`redact`, so that no password reaches a console, a log file, a store or a process list."""

from __future__ import annotations

import re

MASK = "***"
"""What a password is shown as (SQLAlchemy's own mask)."""

_USERINFO = re.compile(r"(?P<head>\b[A-Za-z][\w+.-]*://[^\s:/?#@]*:)[^\s/?#]*(?=@)")
"""The password of a URI's user:password@ (postgresql, mysql, http(s), ...). Greedy up to the
last '@' before the path, so a password holding an unencoded '@' is masked whole."""
_KEYWORD = re.compile(
    r"(?P<head>(?:^|(?<=[?&;\s]))(?:password|passwd|pwd)=)[^&;\s)'\"]*", re.IGNORECASE
)
"""A password given as a key: a query string's `?password=...` or a libpq `password=...`."""


def redact(text: str) -> str:
    """`text` (a URI, or a message that holds URIs) with every password masked."""
    text = _USERINFO.sub(lambda m: m["head"] + MASK, text)
    return _KEYWORD.sub(lambda m: m["head"] + MASK, text)
