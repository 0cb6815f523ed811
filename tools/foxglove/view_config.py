"""`tools/foxglove/foxglove.toml`, loaded and checked once."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from hal.config import Table, load_toml

CONFIG_PATH = Path(__file__).with_name("foxglove.toml")


@dataclass(frozen=True)
class ViewConfig:
    scene_rate_hz: float
    force_colours: int
    strut_width_px: float
    body_height_m: float
    plate_radius_m: float
    wheel_width_m: float
    live_rate_hz: float
    wait_for_client_s: float
    linger_s: float


def load_view_config(path: Path = CONFIG_PATH) -> ViewConfig:
    doc = Table(load_toml(path), str(path))
    s, live = doc.table("scene"), doc.table("live")
    cfg = ViewConfig(
        scene_rate_hz=s.float("rate_hz", "Hz", positive=True),
        force_colours=s.int("force_colours", "-", min=3),
        strut_width_px=s.float("strut_width_px", "px", positive=True),
        body_height_m=1e-3 * s.float("body_height_mm", "mm", positive=True),
        plate_radius_m=1e-3 * s.float("plate_radius_mm", "mm", positive=True),
        wheel_width_m=1e-3 * s.float("wheel_width_mm", "mm", positive=True),
        live_rate_hz=live.float("rate_hz", "Hz", positive=True),
        wait_for_client_s=live.float("wait_for_client_s", "s", nonneg=True),
        linger_s=live.float("linger_s", "s", nonneg=True),
    )
    for t in (s, live, doc):
        t.done()
    return cfg
