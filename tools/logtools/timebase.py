"""Log time: where a simulation's sim time starts on the calendar, and how users write times.

A simulation log's ``log_time`` is its sim time (the firmware's integer ns) plus the run's start
time, so viewers show a real date; the messages keep the sim ns they always had, and the run
metadata records the offset (``sim_epoch_ns``) so the tools give sim time back. The default start
is a fixed date: the same scenario and seed still give the same log, byte for byte.
"""

from __future__ import annotations

import time
from datetime import UTC, datetime

from tools.errors import UsageError

DEFAULT_START = "2026-01-01T00:00:00Z"
EPOCH_KEY = "sim_epoch_ns"  # run metadata: log_time = sim time + this
_ABSOLUTE_DIGITS = 16  # an integer this long is epoch ns (as seconds it would be 300 My)


def rfc3339_ns(text: str) -> int:
    """Epoch ns of an RFC 3339 time (``2026-01-01T00:00:00Z``, offsets allowed, UTC if none)."""
    try:
        dt = datetime.fromisoformat(text.replace("Z", "+00:00").replace("z", "+00:00"))
    except ValueError:
        raise UsageError(f"time '{text}': expected RFC 3339, e.g. {DEFAULT_START}") from None
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=UTC)
    delta = dt - datetime(1970, 1, 1, tzinfo=UTC)
    return (delta.days * 86_400 + delta.seconds) * 1_000_000_000 + delta.microseconds * 1000


def parse_start_time(text: str, what: str = "--start-time") -> int:
    """``now``, epoch ns (an integer) or RFC 3339 -> epoch ns (>= 0)."""
    t = text.strip()
    if t == "now":
        return time.time_ns()
    ns = int(t) if t.isdigit() else rfc3339_ns(t) if ("T" in t or "-" in t[1:]) else None
    if ns is None:
        raise UsageError(f"{what} '{text}': expected now, epoch ns or RFC 3339 ({DEFAULT_START})")
    if ns < 0:
        raise UsageError(f"{what} '{text}': before 1970")
    return ns


def parse_log_time(text: str, log_start_ns: int, what: str) -> int:
    """A time bound of a log: seconds from its first message, epoch ns, or RFC 3339."""
    t = text.strip()
    if t.isdigit() and len(t) >= _ABSOLUTE_DIGITS:
        return int(t)
    if "T" in t or ":" in t:
        return rfc3339_ns(t)
    try:
        s = float(t)
    except ValueError:
        raise UsageError(
            f"{what} '{text}': expected seconds from the log start, epoch ns or RFC 3339"
        ) from None
    if not (s >= 0 and s < 1e12):  # rejects NaN, inf and negatives
        raise UsageError(f"{what} {text}: expected seconds >= 0 from the log start")
    return log_start_ns + round(s * 1e9)


def default_start_ns() -> int:
    """The fixed default start of a simulation log (epoch ns)."""
    return rfc3339_ns(DEFAULT_START)
