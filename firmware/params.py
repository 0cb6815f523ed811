"""Loading the firmware's nominal parameters, `firmware/params.toml`, through `hal.config.Table`.

Every table is parsed by the module that owns it (`from_table` classmethods), all through one
`Table` tree, so any unknown key anywhere is refused and `records` lists every value with its unit
(what `wheelleg params` prints).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from firmware.app_params import BudgetParams, SupervisorParams
from firmware.attitude import AttitudeParams
from firmware.estimator import EstimatorParams
from firmware.geometry import LegGeometry, PlateParams, geometry_from_table, plate_from_table
from firmware.gs import GsParams
from firmware.impedance import impedance_from_table
from firmware.leg_controller import ControllerParams, ControlParams, drive_force_limit
from firmware.mpc import MpcParams
from firmware.pi import PiParams
from firmware.supervisor import SupervisionParams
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
    controllers: ControllerParams
    estimator: EstimatorParams
    attitude: AttitudeParams
    executive: BudgetParams
    supervisor: SupervisorParams
    supervision: SupervisionParams
    records: tuple[ParamRecord, ...]
    source: str
    doc: dict[str, Any]
    hardware: str = "rig"


def load_params(
    path: str | Path | None = None,
    overrides: Sequence[str] = (),
    *,
    period_s: float | None = None,
    hardware: str = "rig",
) -> FirmwareParams:
    """Read and validate `path` (default: the packaged firmware/params.toml).

    overrides: "key=value" strings (e.g. "plate.mass_kg=7.0") applied before validation, so they
    pass the same checks. Raises `hal.errors.ConfigError` with one line naming file and key.
    period_s: the control period the firmware will run at; the adaptive impedance gain is checked
    against Eq. (40) at it. None (`wheelleg params`, tests): the check waits for the controller,
    which is built with its period.
    hardware: what the firmware drives, "rig" or "robot" (`[drives]`: its strut force limit);
    the run's scenario names it (tools.assembly), `wheelleg params` and the tests take the rig.
    """
    p = DEFAULT_PATH if path is None else Path(path)
    source = str(p)
    doc = apply_overrides(load_toml(p), overrides, source)
    root = Table(doc, source)
    geometry = geometry_from_table(root.table("geometry"))
    plate = plate_from_table(root.table("plate"))
    constant, adaptive = impedance_from_table(root.table("impedance"), period_s=period_s)
    limit = drive_force_limit(root.table("drives"), hardware)
    controllers = ControllerParams(
        control=ControlParams.from_table(root.table("control")),
        mpc=MpcParams.from_table(root.table("mpc"), force_limit_n=limit),
        gs=GsParams.from_table(root.table("gs")),
        constant=constant,
        adaptive=adaptive,
        pi=PiParams.from_table(root.table("pi")),
    )
    estimator = EstimatorParams.from_table(root.table("estimator"))
    attitude = AttitudeParams.from_table(root.table("attitude"))
    executive = BudgetParams.from_table(root.table("executive"))
    supervisor = SupervisorParams.from_table(root.table("supervisor"))
    supervision = SupervisionParams.from_table(root.table("supervision"))
    root.done()
    return FirmwareParams(
        geometry=geometry,
        plate=plate,
        controllers=controllers,
        estimator=estimator,
        attitude=attitude,
        executive=executive,
        supervisor=supervisor,
        supervision=supervision,
        records=tuple(root.records),
        source=source,
        doc=doc,
        hardware=hardware,
    )
