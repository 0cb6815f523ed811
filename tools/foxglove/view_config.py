"""`tools/foxglove/foxglove.toml`: how the robot is drawn and how fast a live viewer is fed."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from tools.settings_file import load_settings, setting

CONFIG_PATH = Path(__file__).with_name("foxglove.toml")


@dataclass(frozen=True)
class ViewConfig:
    scene_rate_hz: float = setting("scene.rate_hz", "Hz", positive=True)
    force_colours: int = setting("scene.force_colours", min=3)
    strut_width_px: float = setting("scene.strut_width_px", "px", positive=True)
    body_height_m: float = setting("scene.body_height_mm", "mm", positive=True)
    plate_radius_m: float = setting("scene.plate_radius_mm", "mm", positive=True)
    wheel_width_m: float = setting("scene.wheel_width_mm", "mm", positive=True)
    live_rate_hz: float = setting("live.rate_hz", "Hz", positive=True)
    wait_for_client_s: float = setting("live.wait_for_client_s", "s", nonneg=True)
    linger_s: float = setting("live.linger_s", "s", nonneg=True)


def load_view_config(path: Path = CONFIG_PATH) -> ViewConfig:
    """The view settings at `path`, validated."""
    return load_settings(ViewConfig, path)
