"""Topic patterns, as `mcap` CLI users write them: exact names, globs, regular expressions.

``/fw/leg0/control`` is exact; ``/fw/leg*/control`` or ``/can/*`` is a glob (``*?[``; ``*``
does not cross ``/``, ``**`` does); ``re:^/fw/leg[02]/`` is a Python regular expression
(searched, so anchor it if you mean the whole name).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence

from tools.errors import UsageError

_GLOB = re.compile(r"\*\*|\*|\?|\[[^\]]*\]")


def _glob_regex(pattern: str) -> re.Pattern[str]:
    out, pos = [], 0
    for m in _GLOB.finditer(pattern):
        out.append(re.escape(pattern[pos : m.start()]))
        tok = m.group()
        out.append(".*" if tok == "**" else "[^/]*" if tok == "*" else "[^/]" if tok == "?"
                   else tok)
        pos = m.end()
    out.append(re.escape(pattern[pos:]))
    return re.compile("^" + "".join(out) + r"\Z")


def compile_pattern(pattern: str) -> re.Pattern[str]:
    """The regular expression of one pattern (exact, glob or ``re:``), to be searched."""
    if pattern.startswith("re:"):
        try:
            return re.compile(pattern[3:])
        except re.error as e:
            raise UsageError(f"topic pattern '{pattern}': bad regular expression: {e}") from None
    if _GLOB.search(pattern):
        return _glob_regex(pattern)
    return re.compile("^" + re.escape(pattern) + r"\Z")


def matches(pattern: re.Pattern[str], topic: str) -> bool:
    return pattern.search(topic) is not None


def select(
    topics: Iterable[str], include: Sequence[str] | None, exclude: Sequence[str] = (),
    source: str = "",
) -> list[str]:
    """The topics (in the given order) matched by any `include` (None = all) and no `exclude`.

    A pattern that matches nothing is an error naming the topics there are: a typo would
    otherwise select silently less.
    """
    names = list(topics)
    prefix = f"{source}: " if source else ""
    chosen = names
    if include is not None:
        pats = [(p, compile_pattern(p)) for p in include]
        for text, pat in pats:
            if not any(matches(pat, t) for t in names):
                known = ", ".join(sorted(names)) or "none"
                raise UsageError(f"{prefix}no topic '{text}' (topics: {known})")
        chosen = [t for t in names if any(matches(p, t) for _, p in pats)]
    ex = [compile_pattern(p) for p in exclude]
    return [t for t in chosen if not any(matches(p, t) for p in ex)]
