"""Timing profiles of a run (`tools/profiles.toml`): the one owner of the control period."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from hal.config import Table, load_toml
from hal.errors import ConfigError

PROFILES_PATH = Path(__file__).with_name("profiles.toml")


@dataclass(frozen=True)
class Profile:
    """One control cycle's timing: period, sensor window, modelled compute latency (ns), and the
    bus settings the profile asks of hal/hal.toml (`KEY=VALUE`, applied before the user's --set)."""

    name: str
    period_ns: int
    sensor_window_ns: int
    compute_latency_ns: int
    hal_overrides: tuple[str, ...] = ()

    @property
    def period_s(self) -> float:
        return self.period_ns * 1e-9

    @property
    def actuation_delay_ns(self) -> int:
        """From SYNC to the command on the bus: what the controller compensates (ns)."""
        return self.sensor_window_ns + self.compute_latency_ns


def profile_names(path: Path = PROFILES_PATH) -> tuple[str, ...]:
    return tuple(load_toml(path))


def load_profile(name: str, path: Path = PROFILES_PATH) -> Profile:
    doc = load_toml(path)
    if name not in doc:
        raise ConfigError(f"unknown profile '{name}' (known: {', '.join(doc)})")
    t = Table(doc[name], str(path), name)
    p = Profile(
        name=name,
        period_ns=t.int("period_us", "µs", min=100) * 1000,
        sensor_window_ns=t.int("sensor_window_us", "µs", min=0) * 1000,
        compute_latency_ns=t.int("compute_latency_us", "µs", min=0) * 1000,
        hal_overrides=t.strs("hal_overrides"),
    )
    t.done()
    if p.sensor_window_ns + p.compute_latency_ns >= p.period_ns:
        raise ConfigError(
            f"{path}: profile '{name}': sensor window + compute latency must fit in the period"
        )
    return p
