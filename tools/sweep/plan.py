"""A sweep file expanded into points: one deterministic `wheelleg run` each, all validated first.

Points are the product grid x random samples (or one-at-a-time levels) x terrains x replicates,
in that nesting order. One at a time: the nominal point first, then each axis alone at each of its
values (the other axes' columns at their neutral 1 / 0, empty for a value axis), then the seed
factor; every level shares the run seeds of sample 0, so a factor meets the nominal's noise.
Random axes draw `samples` values each from their own generator, seeded from the sweep's seed and
the axis name (adding an axis leaves the others' draws unchanged). A replicate's run seed is
derived from the sweep's seed, the sample, the terrain and the replicate index — not from the grid
values, so every grid value meets the same noise (common random numbers: a box per grid value
compares like with like). Every point is checked with the run path's own validation
(`tools.assembly.plan_run`) before the sweep starts; the first bad one is one line.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import shlex
import zlib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from firmware.params import DEFAULT_PATH as FIRMWARE_PARAMS
from hal.config import apply_overrides, load_toml
from hal.errors import ConfigError, WheellegError
from hal.hal_config import DEFAULT_HAL_TOML
from plant.params import DEFAULT_PATH as PLANT_PARAMS
from tools.assembly import SECTIONS, plan_run, route_overrides
from tools.lockstep_runner import RunRequest
from tools.scenarios import get_scenario
from tools.set_text import assignment
from tools.sweep.sweep_spec import NEUTRAL, Axis, SweepSpec

SEED_DOMAIN = 0x5EED  # separates the run-seed stream from the axes' draw streams


@dataclass(frozen=True)
class Point:
    """One run of the sweep: its axis values (table columns) and the exact run it stands for."""

    index: int
    point_id: str  # stable across re-plans of the same spec: what --resume matches on
    axes: dict[str, Any]  # axis name -> grid value / drawn value; terrain label; replicate
    run: RunRequest  # every --set of the run (fixed ones first) and its seed; no log path yet
    terrain: str | None  # absolute path or built-in name (a scenario option of `run`)

    @property
    def seed(self) -> int:
        return self.run.seed

    def request(self, out: Path | None) -> RunRequest:
        """The run, logging to `out`."""
        return replace(self.run, out=out)

    def command(self) -> str:
        """The `wheelleg run` line that reproduces this point alone."""
        run = self.run
        words = ["wheelleg", "run", run.scenario]
        if run.controller != "mpc":
            words += ["--controller", run.controller]
        if run.duration_s is not None:
            words += ["--duration", repr(run.duration_s)]
        words += ["--seed", str(run.seed)]
        for o in run.overrides:
            words += ["--set", o]
        if self.terrain is not None:
            words += ["--terrain", _display_path(self.terrain)]
        return shlex.join(words)


def plan(spec: SweepSpec) -> list[Point]:
    """Every point of the sweep, validated; raises one `ConfigError` line for the first bad one."""
    scen = get_scenario(spec.scenario)
    nominal = _Nominal(scen)
    grid = list(itertools.product(*[ax.values for ax in spec.grid])) if spec.grid else [()]
    terrains = list(spec.terrains) or [None]
    n_rep = len(spec.seeds) if isinstance(spec.seeds, tuple) else spec.seeds
    cases = _cases(spec, nominal)
    points: list[Point] = []
    for g in grid:
        for case in cases:
            for ter in terrains:
                for r in range(n_rep):
                    axes: dict[str, Any] = {}
                    controller = spec.controller
                    over = list(spec.fixed)
                    for ax, v in zip(spec.grid, g, strict=True):
                        axes[ax.name] = v
                        if ax.keys == ("controller",):
                            controller = str(v)
                        else:
                            over += _settings(ax, v, nominal, spec)
                    axes.update(case.axes)
                    over += case.over
                    if spec.random:
                        axes["sample"] = case.sample
                    if ter is not None:
                        axes["terrain"] = ter.label
                    axes["replicate"] = r
                    if case.seed is not None:
                        seed = case.seed
                    elif isinstance(spec.seeds, tuple):
                        seed = spec.seeds[r]
                    else:
                        seed = run_seed(spec.seed, case.sample, ter.label if ter else "", r)
                    pid = _point_id(spec, controller, over, ter.label if ter else None, seed)
                    path = ter.path if ter else None
                    extra = (assignment("terrain", path),) if path is not None else ()
                    run = RunRequest(scen.name, controller, tuple(over), spec.duration_s, seed,
                                     extra_scenario_options=extra)
                    points.append(Point(len(points), pid, axes, run, path))
    for p in points:
        validate(spec, p)
    return points


@dataclass(frozen=True)
class _Case:
    """One drawn robot (a random sample) or one factor's level (one at a time)."""

    sample: int  # the run seeds' stream: one at a time shares sample 0 (common random numbers)
    axes: dict[str, Any]
    over: list[str]
    seed: int | None = None  # the seed factor's run seed


def _cases(spec: SweepSpec, nominal: _Nominal) -> list[_Case]:
    """The random draws, or the one-at-a-time levels (nominal first), or the one plain case."""
    if spec.random:
        draws = {ax.name: draw(ax, spec.seed, spec.samples) for ax in spec.random}
        return [
            _Case(s, {ax.name: draws[ax.name][s] for ax in spec.random},
                  [o for ax in spec.random
                   for o in _settings(ax, draws[ax.name][s], nominal, spec)])
            for s in range(spec.samples)
        ]
    if not (spec.ofat or spec.ofat_seeds):
        return [_Case(0, {}, [])]
    neutral = {ax.name: NEUTRAL.get(ax.apply) for ax in spec.ofat}
    cases = [_Case(0, {**neutral, "factor": "nominal"}, [])]
    for ax in spec.ofat:
        for v in ax.values:
            level = {**neutral, ax.name: v, "factor": f"{ax.name}={_short(v)}"}
            cases.append(_Case(0, level, _settings(ax, v, nominal, spec)))
    for sd in spec.ofat_seeds:
        cases.append(_Case(0, {**neutral, "factor": f"seed={sd}"}, [], seed=sd))
    return cases


def validate(spec: SweepSpec, p: Point) -> None:
    """The run path's own checks of one point (parameter files, scenario options, terrain)."""
    req = p.request(None)
    try:
        plan_run(req.scenario, req.controller, req.overrides, req.duration_s,
                 req.extra_scenario_options)
    except WheellegError as e:
        where = ", ".join(f"{k}={_short(v)}" for k, v in p.axes.items())
        raise ConfigError(f"{spec.path}: point {p.index} ({where}): {e}") from None


def draw(ax: Axis, seed: int, n: int) -> list[float]:
    """`n` draws of a random axis from its own generator (sweep seed, axis name)."""
    rng = np.random.default_rng([seed, zlib.crc32(ax.name.encode())])
    a, b = ax.params
    if ax.dist == "uniform":
        x = rng.uniform(a, b, n)
    elif ax.dist == "log-uniform":
        x = np.exp(rng.uniform(math.log(a), math.log(b), n))
    else:
        x = rng.normal(a, b, n)
    return [float(v) for v in x]


def run_seed(seed: int, sample: int, terrain: str, replicate: int) -> int:
    """A run seed derived from the sweep seed and the point's sample, terrain and replicate."""
    ter = zlib.crc32(terrain.encode())
    ss = np.random.SeedSequence([seed, SEED_DOMAIN, sample, ter, replicate])
    return int(ss.generate_state(1, np.uint32)[0] & 0x7FFFFFFF)


def _settings(ax: Axis, v: Any, nominal: _Nominal, spec: SweepSpec) -> list[str]:
    out = []
    for key in ax.keys:
        if ax.apply == "value":
            value = v
        else:
            value = _combine(nominal.get(key, spec), v, ax.apply, key, spec)
        out.append(assignment(key, value))
    return out


def _combine(nom: Any, v: float, apply: str, key: str, spec: SweepSpec) -> Any:
    if isinstance(nom, list):
        return [_combine(x, v, apply, key, spec) for x in nom]
    if isinstance(nom, bool) or not isinstance(nom, int | float):
        raise ConfigError(f"{spec.path}: '{key}' = {nom!r} is not a number: cannot {apply} it")
    out = nom * v if apply == "scale" else nom + v
    return round(out) if isinstance(nom, int) else float(out)


class _Nominal:
    """The value a --set key has before the sweep touches it: the file it routes to."""

    def __init__(self, scen) -> None:
        self._scen = scen
        self._docs: dict[str, dict] = {}

    def _doc(self, target: str) -> dict:
        if target not in self._docs:
            opts = self._scen.options_doc()
            self._docs[target] = {
                "plant": lambda: load_toml(PLANT_PARAMS),
                "hal": lambda: load_toml(DEFAULT_HAL_TOML),
                "scenario": lambda: opts,
                "firmware": lambda: apply_overrides(
                    load_toml(FIRMWARE_PARAMS),
                    opts.get("firmware_overrides", []),
                    FIRMWARE_PARAMS.name,
                ),
            }[target]()
        return self._docs[target]

    def get(self, key: str, spec: SweepSpec) -> Any:
        routed = route_overrides([f"{key}=0"])
        target, (sub,) = next((t, getattr(routed, t)) for t in SECTIONS if getattr(routed, t))
        sub_key = sub.split("=", 1)[0]
        doc = self._doc(target)
        try:
            apply_overrides(doc, [sub], f"{spec.path}: {target}")  # the same unknown-key check
        except ConfigError as e:
            raise ConfigError(f"{e} (axis key '{key}')") from None
        node: Any = doc
        for part in sub_key.split("."):
            node = node[part]
        return node


def _short(v: Any) -> str:
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def _display_path(path: str) -> str:
    """A terrain path relative to the working folder when it is below it (shorter commands)."""
    p = Path(path)
    if not p.is_absolute():
        return path
    try:
        return os.path.relpath(p) if p.is_relative_to(Path.cwd()) else path
    except ValueError:
        return path


def _point_id(
    spec: SweepSpec, controller: str, over: list[str], terrain: str | None, seed: int
) -> str:
    ident = {
        "scenario": spec.scenario,
        "controller": controller,
        "duration_s": spec.duration_s,
        "overrides": over,
        "terrain": terrain,
        "seed": seed,
    }
    return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:16]
