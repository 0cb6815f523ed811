"""Loading the firmware's nominal parameters, `firmware/params.toml`, through `hal.config.Table`.

This module parses the tables the kinematics owns, `[geometry]` and `[plate]` (keys of
docs/conventions.md), validating each at load. Other top-level tables (`[mpc]`, `[impedance]`,
...) belong to other modules: they are left untouched in `FirmwareParams.doc` for their owners to
parse with their own `Table`, so they are neither read nor refused here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from firmware.geometry import LegGeometry, PlateParams, geometry_from_table, plate_from_table
from hal.config import ParamRecord, Table, apply_overrides, load_toml

DEFAULT_PATH = Path(__file__).with_name("params.toml")
"""The packaged nominal parameter file."""


@dataclass(frozen=True, eq=False)
class FirmwareParams:
    """What the firmware believes about its leg.

    geometry, plate: parsed and validated. records: every value read, with its unit.
    source: the file it came from. doc: the raw TOML document after overrides (all tables).
    """

    geometry: LegGeometry
    plate: PlateParams
    records: tuple[ParamRecord, ...]
    source: str
    doc: dict[str, Any]


def load_params(
    path: str | Path | None = None, overrides: Sequence[str] = ()
) -> FirmwareParams:
    """Read and validate `path` (default: the packaged firmware/params.toml).

    overrides: "key=value" strings (e.g. "plate.mass_kg=7.0") applied before validation, so they
    pass the same checks. Raises `hal.errors.ConfigError` with one line naming file and key.
    """
    p = DEFAULT_PATH if path is None else Path(path)
    source = str(p)
    doc = apply_overrides(load_toml(p), overrides, source)
    root = Table(doc, source)
    # root.done() is deliberately not called: other owners' tables live beside ours
    geometry = geometry_from_table(root.table("geometry"))
    plate = plate_from_table(root.table("plate"))
    return FirmwareParams(
        geometry=geometry,
        plate=plate,
        records=tuple(root.records),
        source=source,
        doc=doc,
    )
