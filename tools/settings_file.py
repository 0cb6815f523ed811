"""A tools settings file read into a frozen dataclass that declares it: one loader for all of them.

Each field of the dataclass names its TOML key (``section.name``), unit and bounds with `setting`;
`load_settings` reads every field through `hal.config.Table` (typed, bounds checked, unknown keys
refused, one line naming file and key). A length given in mm in the file is held in m.
"""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path
from typing import Any, TypeVar

from hal.config import Table, load_toml

T = TypeVar("T")
TO_SI = {"mm": 1e-3}
"""File unit -> factor to the SI unit the code holds (the field name says which, e.g. ``_m``)."""


def setting(key: str, unit: str = "-", **bounds: Any) -> Any:
    """A dataclass field read from `key` (``section.name``) in `unit`, with `Table` bounds
    (``min``, ``max``, ``positive``, ``nonneg``)."""
    return dataclasses.field(metadata={"key": key, "unit": unit, "bounds": bounds})


def load_settings(cls: type[T], path: Path) -> T:
    """`cls` filled from the TOML file at `path`; raises one `ConfigError` line on a bad file."""
    doc = Table(load_toml(path), str(path))
    tables: dict[str, Table] = {}
    types = typing.get_type_hints(cls)
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        section, name = f.metadata["key"].split(".")
        t = tables.get(section) or tables.setdefault(section, doc.table(section))
        unit, bounds = f.metadata["unit"], f.metadata["bounds"]
        if types[f.name] is int:
            values[f.name] = t.int(name, unit, **bounds)
        else:
            values[f.name] = TO_SI.get(unit, 1.0) * t.float(name, unit, **bounds)
    for t in (*tables.values(), doc):
        t.done()
    return cls(**values)
