"""Typed, validated reading of TOML parameter files.

Every parameter file in wheelleg (`firmware/params.toml`, `plant/robot.toml`, `hal/hal.toml`,
scenario files) is read through `Table`, so that every mistake gets one line naming the file and
the dotted key, unknown keys are errors, and every value read is recorded with its unit (that
record is what `wheelleg params` prints).

Units live in the key's suffix (`_m`, `_kg`, `_s`, `_n`, `_deg`, ...); `Table` takes the unit as a
label only: conversion to SI happens in the module that owns the value.

Overrides (`--set mpc.nc=4`) are applied to the raw document before validation by
`apply_overrides`, so an override goes through exactly the same checks as the file.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hal.errors import ConfigError


@dataclass(frozen=True)
class ParamRecord:
    """One value read from a parameter file: dotted key, value, unit label."""

    key: str
    value: Any
    unit: str


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; any I/O or syntax problem becomes one `ConfigError` line."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{p}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory, expected a TOML file") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: invalid TOML: {e}") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{p}: not UTF-8 text (byte {e.start}), expected a TOML file") from None
    except OSError as e:
        raise ConfigError(f"{p}: cannot read: {e.strerror}") from None


def parse_override(text: str) -> tuple[str, Any]:
    """Parse `KEY=VALUE`; VALUE is a TOML literal (`4`, `0.5`, `true`, `"adaptive"`, `[1, 2]`).

    A bare word that is not a TOML literal is taken as a string, so `--set mode=adaptive` works.
    """
    if "=" not in text:
        raise ConfigError(f"override '{text}': expected KEY=VALUE")
    key, raw = text.split("=", 1)
    key = key.strip()
    raw = raw.strip()
    if not key or any(not part for part in key.split(".")):
        raise ConfigError(f"override '{text}': empty key")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        if raw and all(c.isalnum() or c in "-_." for c in raw):
            value = raw
        else:
            raise ConfigError(f"override '{text}': cannot parse value '{raw}'") from None
    return key, value


def apply_overrides(doc: dict[str, Any], overrides: Iterable[str], source: str) -> dict[str, Any]:
    """Return a copy of `doc` with each `KEY=VALUE` applied; the key must already exist."""
    out = _deep_copy(doc)
    for text in overrides:
        key, value = parse_override(text)
        node: Any = out
        parts = key.split(".")
        for i, part in enumerate(parts[:-1]):
            if not isinstance(node, dict) or part not in node:
                raise ConfigError(
                    f"{source}: unknown key '{'.'.join(parts[: i + 1])}' in override '{text}'"
                )
            node = node[part]
        if not isinstance(node, dict) or parts[-1] not in node:
            raise ConfigError(f"{source}: unknown key '{key}' in override '{text}'")
        old = node[parts[-1]]
        if isinstance(old, dict):
            raise ConfigError(f"{source}: '{key}' is a table, not a value")
        if isinstance(old, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        node[parts[-1]] = value
    return out


def _deep_copy(doc: Any) -> Any:
    if isinstance(doc, dict):
        return {k: _deep_copy(v) for k, v in doc.items()}
    if isinstance(doc, list):
        return [_deep_copy(v) for v in doc]
    return doc


class Table:
    """A validated view of one TOML table.

    Read each key once with a typed getter; call `done()` at the end so that any key nobody read
    (a typo, a stale option) is refused. `records` collects (key, value, unit) for every value read,
    shared with sub-tables.
    """

    def __init__(
        self,
        data: dict[str, Any],
        source: str,
        prefix: str = "",
        records: list[ParamRecord] | None = None,
    ) -> None:
        if not isinstance(data, dict):
            raise ConfigError(f"{source}: '{prefix or '<root>'}' must be a table")
        self._data = data
        self._source = source
        self._prefix = prefix
        self._seen: set[str] = set()
        self.records: list[ParamRecord] = records if records is not None else []

    # -- helpers -----------------------------------------------------------------------------
    def key(self, name: str) -> str:
        """The dotted key of `name` in this table."""
        return f"{self._prefix}.{name}" if self._prefix else name

    def error(self, name: str, problem: str) -> ConfigError:
        """A `ConfigError` naming the file and dotted key (for checks made by the caller)."""
        return ConfigError(f"{self._source}: '{self.key(name)}' {problem}")

    def names(self) -> tuple[str, ...]:
        """The keys this table has (for tables whose keys are names, e.g. per-signal limits)."""
        return tuple(self._data)

    def has(self, name: str) -> bool:
        return name in self._data

    def _get(self, name: str, default: Any) -> Any:
        self._seen.add(name)
        if name not in self._data:
            if default is _REQUIRED:
                raise self.error(name, "is missing")
            return default
        return self._data[name]

    def _record(self, name: str, value: Any, unit: str) -> None:
        self.records.append(ParamRecord(self.key(name), value, unit))

    # -- typed getters -------------------------------------------------------------------------
    def table(self, name: str) -> Table:
        """A required sub-table."""
        value = self._get(name, _REQUIRED)
        if not isinstance(value, dict):
            raise self.error(name, "must be a table")
        return Table(value, self._source, self.key(name), self.records)

    def float(
        self,
        name: str,
        unit: str,
        *,
        default: Any = None,
        min: float | None = None,
        max: float | None = None,
        positive: bool = False,
        nonneg: bool = False,
    ) -> float:
        """A finite real number with optional bounds (ints are accepted)."""
        value = self._get(name, _REQUIRED if default is None else default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(name, f"must be a number [{unit}] (got {value!r})")
        v = float(value)
        self._check_range(name, v, unit, min, max, positive, nonneg)
        self._record(name, v, unit)
        return v

    def int(
        self,
        name: str,
        unit: str = "-",
        *,
        default: Any = None,
        min: int | None = None,
        max: int | None = None,
    ) -> int:
        """An integer with optional bounds."""
        value = self._get(name, _REQUIRED if default is None else default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(name, f"must be an integer (got {value!r})")
        self._check_range(name, value, unit, min, max, False, False)
        self._record(name, value, unit)
        return value

    def bool(self, name: str, *, default: Any = None) -> bool:
        value = self._get(name, _REQUIRED if default is None else default)
        if not isinstance(value, bool):
            raise self.error(name, f"must be true or false (got {value!r})")
        self._record(name, value, "-")
        return value

    def str(self, name: str, *, choices: Sequence[str] | None = None, default: Any = None) -> str:
        value = self._get(name, _REQUIRED if default is None else default)
        if not isinstance(value, str):
            raise self.error(name, f"must be a string (got {value!r})")
        if choices is not None and value not in choices:
            raise self.error(name, f"must be one of {', '.join(choices)} (got {value!r})")
        self._record(name, value, "-")
        return value

    def strs(self, name: str, *, default: Any = None) -> tuple[str, ...]:
        """A list of strings."""
        value = self._get(name, _REQUIRED if default is None else default)
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise self.error(name, f"must be a list of strings (got {value!r})")
        self._record(name, list(value), "-")
        return tuple(value)

    def floats(
        self,
        name: str,
        unit: str,
        *,
        length: int | None = None,
        default: Any = None,
        min: float | None = None,
        max: float | None = None,
        positive: bool = False,
        nonneg: bool = False,
    ) -> tuple[float, ...]:
        """A list of finite reals, optionally of a fixed length, each within the bounds."""
        value = self._get(name, _REQUIRED if default is None else default)
        if not isinstance(value, list) or any(
            isinstance(v, bool) or not isinstance(v, int | float) for v in value
        ):
            raise self.error(name, f"must be a list of numbers [{unit}] (got {value!r})")
        if length is not None and len(value) != length:
            raise self.error(name, f"must have {length} elements (got {len(value)})")
        out = tuple(float(v) for v in value)
        for v in out:
            self._check_range(name, v, unit, min, max, positive, nonneg)
        self._record(name, list(out), unit)
        return out

    def value(self, name: str, *, default: Any = None) -> Any:
        """A value of any TOML type, checked by the caller (e.g. a list of mixed scalars)."""
        value = self._get(name, _REQUIRED if default is None else default)
        self._record(name, value, "-")
        return value

    def done(self) -> None:
        """Refuse any key of this table that no getter read."""
        unknown = sorted(set(self._data) - self._seen)
        if unknown:
            raise self.error(unknown[0], "is not a known parameter")

    # -- internals ----------------------------------------------------------------------------
    def _check_range(self, name, v, unit, lo, hi, positive, nonneg) -> None:
        if isinstance(v, float) and not math.isfinite(v):
            raise self.error(name, f"must be finite (got {v})")
        if positive and not v > 0:
            raise self.error(name, f"must be positive (got {v} {unit})")
        if nonneg and v < 0:
            raise self.error(name, f"must not be negative (got {v} {unit})")
        if lo is not None and v < lo:
            raise self.error(name, f"must be >= {lo} {unit} (got {v})")
        if hi is not None and v > hi:
            raise self.error(name, f"must be <= {hi} {unit} (got {v})")


_REQUIRED = object()
