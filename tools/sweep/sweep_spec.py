"""A sweep file (TOML): the scenario, its fixed options, and the axes to vary.

```toml
scenario = "speed-bumps"
seed = 1                       # the sweep's own seed: random draws and derived run seeds
seeds = 5                      # replicates per point, run seeds derived (or run_seeds = [1, 2])
duration_s = 2.0               # optional: simulated seconds of every run (default: the scenario's)
controller = "mpc"             # optional
set = ["mpc.np=5"]             # optional: fixed --set overrides of every point
pass = ["pitch_p2p_deg < 2.4"] # optional: criteria (summary's worst direction, pass fraction)
samples = 8                    # random draws (needed with [random])

[grid]                         # every combination; a name without a dot is a scenario option
impedance = ["adaptive", "constant"]
"plant.body.total_mass_kg" = { values = [0.8, 1.2], apply = "scale" }

[random]                       # `samples` joint draws, one generator per axis from `seed`
"plant.body.com_forward_m" = { dist = "uniform", low = -0.05, high = 0.05, apply = "offset" }
"plant.sensors.load_cell_bias_n" = { dist = "normal", mean = 5.0, std = 1.0 }

[random.friction]              # one axis moving several keys together
dist = "log-uniform"
low = 1.0
high = 2.0
apply = "scale"
keys = ["plant.actuator.static_friction_coeff", "plant.actuator.dynamic_friction_coeff"]

[terrain]                      # relative to this file; a built-in name ("speed-bumps") also works
files = ["../tests/data/bump1_near.csv"]   # or: folder = "../tests/data" (every *.csv in it)
```

One factor at a time (instead of [random]): the nominal point, then each axis alone at each of
its listed values with every other axis nominal (no override: the files' own values);
`seed = [...]` in it is the noise as one factor (the nominal robot at those run seeds).

```toml
[one_at_a_time]
body_mass = { values = [0.8, 1.2], apply = "scale", keys = ["plant.body.total_mass_kg"] }
"plant.body.com_lateral_m" = { values = [-0.05, 0.05], apply = "offset" }
seed = [2, 3]
```

`apply`: "value" (the key is set to the axis value), "scale" (nominal x value) or "offset"
(nominal + value); the nominal is the key's value in the file it routes to (after the scenario's
own firmware overrides), so the sweep never copies a parameter. `keys` lets one axis move several
keys together. Errors are one line naming the file and the key.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hal.config import Table, load_toml
from hal.errors import ConfigError
from tools.assembly import CONTROLLERS

APPLY = ("value", "scale", "offset")
OFAT = "one_at_a_time"
NEUTRAL = {"scale": 1.0, "offset": 0.0}  # an axis value that leaves its key at the nominal
DISTS = ("uniform", "normal", "log-uniform")
RESERVED = (
    "point", "point_id", "status", "error", "final_mode", "wall_s", "seed", "replicate",
    "sample", "terrain", "command", "log", "factor",
)  # bookkeeping columns of the results table: no axis may take these names
RUN_FIELDS = ("controller",)  # axis names that set a RunRequest field instead of a --set key


@dataclass(frozen=True)
class Axis:
    """One swept quantity: its column name, the keys it moves and how, its values or law."""

    name: str
    keys: tuple[str, ...]  # --set keys (routed like `wheelleg run --set`), or a RunRequest field
    apply: str  # value | scale | offset
    values: tuple[Any, ...] = ()  # grid axes
    dist: str = ""  # random axes: uniform | normal | log-uniform
    params: tuple[float, float] = (0.0, 0.0)  # (low, high) or (mean, std)


@dataclass(frozen=True)
class Terrain:
    """A terrain of the sweep: the label in the table (as written in the spec) and what to load."""

    label: str
    path: str  # absolute path, or a built-in terrain name


@dataclass(frozen=True)
class SweepSpec:
    path: Path
    name: str
    scenario: str
    controller: str
    duration_s: float | None
    seed: int
    seeds: tuple[int, ...] | int  # explicit run seeds, or a replicate count
    fixed: tuple[str, ...]
    criteria: tuple[str, ...]
    samples: int
    grid: tuple[Axis, ...]
    random: tuple[Axis, ...]
    terrains: tuple[Terrain, ...]
    ofat: tuple[Axis, ...] = ()  # [one_at_a_time] axes: each alone at each of its values
    ofat_seeds: tuple[int, ...] = ()  # the noise as one factor: the nominal robot at these seeds


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate the sweep file's own structure (keys are checked later, per point)."""
    p = Path(path)
    src = str(p)
    doc = load_toml(p)
    t = Table(doc, src)
    name = t.str("name", default=p.stem)
    scenario = t.str("scenario")
    controller = t.str("controller", default="mpc", choices=CONTROLLERS)
    duration = t.float("duration_s", "s", positive=True) if t.has("duration_s") else None
    seed = t.int("seed", min=0)
    if t.has("seeds") and t.has("run_seeds"):
        raise t.error("run_seeds", "give either seeds = COUNT or run_seeds = [...]")
    seeds: tuple[int, ...] | int = t.int("seeds", min=1, default=1)
    if t.has("run_seeds"):
        listed = t.floats("run_seeds", "-", nonneg=True)
        if not listed or any(v != int(v) for v in listed) or len(set(listed)) != len(listed):
            raise t.error("run_seeds", "must be distinct non-negative integers")
        seeds = tuple(int(v) for v in listed)
    fixed = t.strs("set", default=[])
    criteria = t.strs("pass", default=[])
    grid = tuple(_grid_axis(src, st, n, v) for st, n, v in _section(t, doc, "grid"))
    random = tuple(_random_axis(src, st, n, v) for st, n, v in _section(t, doc, "random"))
    if random:
        samples = t.int("samples", min=1)
    elif t.has("samples"):
        raise t.error("samples", "needs a [random] table")
    else:
        samples = 1
    ofat, ofat_seeds = _one_at_a_time(src, t, doc) if t.has(OFAT) else ((), ())
    if t.has(OFAT) and random:
        raise t.error(OFAT, "give either [random] or [one_at_a_time]")
    n_rep = len(seeds) if isinstance(seeds, tuple) else seeds
    if ofat_seeds and n_rep != 1:
        raise t.error(OFAT, "'seed' as a factor needs one run seed per point (seeds = 1)")
    terrains = _terrains(t.table("terrain"), p.parent) if t.has("terrain") else ()
    t.done()
    _check_axes(src, [*grid, *random, *ofat], fixed, bool(terrains))
    return SweepSpec(
        p, name, scenario, controller, duration, seed, seeds, fixed, criteria, samples, grid,
        random, terrains, ofat, ofat_seeds,
    )


def route_key(name: str) -> str:
    """An axis name as a --set key: a name without a dot is a scenario option."""
    if name in RUN_FIELDS or "." in name:
        return name
    return f"scenario.{name}"


def _section(t: Table, doc: dict[str, Any], section: str) -> list[tuple[Table, str, Any]]:
    """(the section's Table, axis name, raw entry) per axis: the entry's type picks its form."""
    if not t.has(section):
        return []
    st = t.table(section)
    return [(st, n, doc[section][n]) for n in st.names()]


def _check_axes(src: str, axes: list[Axis], fixed: tuple[str, ...], terrains: bool) -> None:
    seen: dict[str, str] = {}
    for ax in axes:
        if ax.name in RESERVED:
            raise ConfigError(f"{src}: axis '{ax.name}' uses a reserved column name")
        for k in ax.keys:
            if k in seen:
                raise ConfigError(
                    f"{src}: key '{k}' is moved by two axes ('{seen[k]}', '{ax.name}')"
                )
            seen[k] = ax.name
    names = [ax.name for ax in axes]
    if len(set(names)) != len(names):
        raise ConfigError(f"{src}: an axis name is used in both [grid] and [random]")
    fixed_keys = {s.split("=", 1)[0].strip() for s in fixed}
    for k in seen:
        if k in fixed_keys:
            raise ConfigError(f"{src}: key '{k}' is both in 'set' and axis '{seen[k]}'")
    if terrains and ("scenario.terrain" in seen or "scenario.terrain" in fixed_keys):
        raise ConfigError(f"{src}: terrain given both by [terrain] and by a key")


def _keys(name: str, at: Table) -> tuple[str, ...]:
    if not at.has("keys"):
        return (route_key(name),)
    keys = at.strs("keys")
    if not keys:
        raise at.error("keys", "must not be empty")
    return tuple(route_key(k) for k in keys)


def _grid_axis(src: str, gt: Table, name: str, raw: Any) -> Axis:
    dotted = gt.key(name)
    if isinstance(raw, dict):
        at = gt.table(name)
        if not at.has("values"):
            raise at.error("values", "is missing")
        values = at.value("values")
        apply = at.str("apply", default="value", choices=APPLY)
        keys = _keys(name, at)
        at.done()
    else:
        values, apply, keys = gt.value(name), "value", (route_key(name),)
    if not isinstance(values, list) or not values:
        raise ConfigError(f"{src}: '{dotted}' must be a non-empty list of values")
    if any(isinstance(v, dict) for v in values):
        raise ConfigError(f"{src}: '{dotted}' values must not be tables")
    if apply != "value" and any(
        isinstance(v, bool) or not isinstance(v, int | float) for v in values
    ):
        raise ConfigError(f"{src}: '{dotted}' with apply = \"{apply}\" needs numbers")
    if len(set(map(repr, values))) != len(values):
        raise ConfigError(f"{src}: '{dotted}' lists a value twice")
    fields = [k for k in keys if k in RUN_FIELDS]
    if fields and (apply != "value" or len(keys) > 1):
        raise ConfigError(f"{src}: '{dotted}': '{fields[0]}' takes listed values only")
    return Axis(name, keys, apply, values=tuple(values))


def _one_at_a_time(
    src: str, t: Table, doc: dict[str, Any]
) -> tuple[tuple[Axis, ...], tuple[int, ...]]:
    """The [one_at_a_time] axes (grid-axis form: the off-nominal values) and the seed factor."""
    axes: list[Axis] = []
    seeds: tuple[int, ...] = ()
    for st, n, raw in _section(t, doc, OFAT):
        if n == "seed":
            listed = st.floats("seed", "-", nonneg=True)
            if not listed or any(v != int(v) for v in listed) or len(set(listed)) != len(listed):
                raise st.error("seed", "must be distinct non-negative integers")
            seeds = tuple(int(v) for v in listed)
            continue
        ax = _grid_axis(src, st, n, raw)
        if any(k in RUN_FIELDS for k in ax.keys):
            raise ConfigError(
                f"{src}: '{st.key(n)}': a run option is a [grid] axis, not one at a time"
            )
        if NEUTRAL.get(ax.apply) in ax.values:
            raise ConfigError(f"{src}: '{st.key(n)}' lists the nominal ({NEUTRAL[ax.apply]})")
        axes.append(ax)
    if not axes and not seeds:
        raise t.error(OFAT, "must list at least one axis")
    return tuple(axes), seeds


def _random_axis(src: str, rt: Table, name: str, raw: Any) -> Axis:
    dotted = rt.key(name)
    if not isinstance(raw, dict):
        raise ConfigError(f"{src}: '{dotted}' must be a table {{ dist = ..., ... }}")
    at = rt.table(name)
    dist = at.str("dist", choices=DISTS)
    if dist == "normal":
        params = (at.float("mean", "-"), at.float("std", "-", positive=True))
    else:
        lo = at.float("low", "-", positive=dist == "log-uniform")
        hi = at.float("high", "-", positive=dist == "log-uniform")
        if not hi > lo:
            raise at.error("high", f"must be above low ({lo})")
        params = (lo, hi)
    apply = at.str("apply", default="value", choices=APPLY)
    keys = _keys(name, at)
    at.done()
    if any(k in RUN_FIELDS for k in keys):
        raise ConfigError(f"{src}: '{dotted}': a run option cannot be drawn at random")
    return Axis(name, keys, apply, dist=dist, params=params)


def _terrains(tt: Table, base: Path) -> tuple[Terrain, ...]:
    from plant.terrain import BUILTIN

    if tt.has("files") == tt.has("folder"):
        raise tt.error("files", "give either files = [...] or folder = \"...\"")
    out: list[Terrain] = []
    if tt.has("files"):
        files = tt.strs("files")
        if not files:
            raise tt.error("files", "must not be empty")
        for f in files:
            builtin = f in BUILTIN or f == "flat"
            out.append(Terrain(f, f if builtin else str((base / f).resolve())))
        if len({x.label for x in out}) != len(out):
            raise tt.error("files", "lists a terrain twice")
    else:
        folder = tt.str("folder")
        d = (base / folder).resolve()
        if not d.is_dir():
            raise tt.error("folder", f"is not a folder ({d})")
        found = sorted(d.glob("*.csv"))
        if not found:
            raise tt.error("folder", f"has no *.csv terrain files ({d})")
        prefix = folder.rstrip("/")
        out = [Terrain(f"{prefix}/{f.name}", str(f)) for f in found]
    tt.done()
    return tuple(out)
