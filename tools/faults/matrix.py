"""The fault matrix: every fault kind on its target, on a short scenario, judged from the log.

Each row is one lockstep run with one fault from `ONSET_S` (the rig's plate is moving then; on the
robot the controllers have been ACTIVE for 0.2 s), compared with the same scenario and seed run
without faults. What the table says, and where it comes from (nothing of the firmware's insides):

- detected after N cycles: control periods from onset to the first BRAKE command the firmware
  puts on the bus (the RPDO frames it sends, as logged); "never" if it does not (for a node
  lost before activation: "never" once it commands FORCE);
- reaction: the reason of the firmware's first FAULT/SAFE transition after onset (the log's
  /fw/mode, for the reader; the verdict does not use it);
- state reached: `RunResult.final_mode`;
- max plate deviation after onset: true plate position vs the fault-free run, mm (max over legs);
- max body attitude after onset: |roll|, |pitch| of the true body, deg (robot only);
- invalid readings used: polls at which an invalid reading (out of its DBC range, corrupted,
  late, an implausible jump: the injector's `frame` events on /faults) reached the firmware and
  its commands changed while it was commanding FORCE, i.e. a controller ran on that cycle.
  Must be 0.

A row passes when its expectation holds: "detect" = BRAKE commanded and 0 invalid readings used;
"inactive" (a node lost before activation) = no FORCE command after onset; "tolerate" = still
ACTIVE, plate within `tolerance_mm` of the fault-free run, 0 invalid readings used.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hal.codec import load_protocol
from tools.faults.inject import FAULTS_TOPIC
from tools.lockstep_runner import RunRequest, run_scenario
from tools.logtools.series import LogSeries, load_series
from tools.profiles import load_profile
from tools.truth import TRUTH_TOPIC

ONSET_S = 0.5
RIG, ROBOT = "leg-bezier", "speed-bumps"
DURATION_S = {RIG: 0.8, ROBOT: 0.8}
MODE_TOPIC = "/fw/mode"


@dataclass(frozen=True)
class Row:
    """One fault of the matrix; `{t}` in `spec` is the onset in s."""

    name: str
    spec: str
    scenario: str = RIG
    expect: str = "detect"  # detect | inactive | tolerate
    tolerance_mm: float = 0.0
    overrides: tuple[str, ...] = ()
    onset_s: float = ONSET_S


ROWS: tuple[Row, ...] = (
    Row("drop 2 frames", "drop:leg0.3@{t}s,count=2"),
    Row("drop p=0.3", "drop:leg0.3@{t}s,p=0.3"),
    Row("delay 2T", "delay:leg0.3@{t}s,by=6ms"),
    Row("corrupt CRC", "corrupt:leg0.3@{t}s,what=crc"),
    Row("frozen counter", "corrupt:leg0.3@{t}s,what=counter"),
    Row("payload bits", "corrupt:leg0.3@{t}s,what=bits,bits=3"),
    Row("stuck encoder", "stuck:leg0.3.strut_length@{t}s"),
    Row("force out of range", "range:leg0.3.strut_force@{t}s"),
    Row("length jump 20 mm", "rate:leg0.3.strut_length@{t}s,step=0.02"),
    Row("node silent", "silent:leg0.3@{t}s"),
    Row("node silent in STANDBY", "silent:leg0.3@{t}s", expect="inactive",
        overrides=("scenario.enable_at_s=0.1",), onset_s=0.03),
    Row("bus-off", "bus_off:leg0@{t}s"),
    Row("babbling node 30 ms", "babble:leg0@{t}s+30ms,id=0x001"),
    Row("babble, fw end only", "babble:leg0@{t}s+30ms,id=0x001,ends=fw"),
    Row("drive ignores commands", "drive_ignore:leg0.3@{t}s"),
    Row("drive EMCY", "drive_emcy:leg0.3@{t}s"),
    Row("drive NMT stopped", "drive_nmt:leg0.3@{t}s,state=4"),
    Row("drive brakes itself", "drive_brake:leg0.3@{t}s"),
    Row("strut jammed", "strut_jam:leg0.3@{t}s"),
    Row("load cell +200 N", "loadcell_bias:leg0.3@{t}s,bias_n=200"),
    Row("load cell dead", "loadcell_dead:leg0.3@{t}s"),
    Row("IMU loss", "imu_loss:body@{t}s", scenario=ROBOT),
)


@dataclass
class Result:
    name: str
    spec: str
    scenario: str
    expect: str
    detected_cycles: int  # -1 = never
    reaction: str
    state: str
    max_plate_dev_mm: float
    max_body_attitude_deg: float  # NaN on the rig (its base is fixed)
    invalid_used: int
    force_after_onset: int  # FORCE commands sent after onset (the "inactive" expectation)
    passed: bool

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        if math.isnan(d["max_body_attitude_deg"]):
            d["max_body_attitude_deg"] = None
        return d


def row_spec(row: Row) -> str:
    return row.spec.format(t=repr(row.onset_s))


def run_row(row: Row, out_dir: Path, nominal: dict[str, np.ndarray], seed: int = 1) -> Result:
    """Run one row (and its fault-free reference once per scenario, kept in `nominal`)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    key = f"{row.scenario}|{'|'.join(row.overrides)}"
    if key not in nominal:
        nominal[key] = _run(row, out_dir / f"nominal-{len(nominal)}.mcap", (), seed)[1]
    spec = row_spec(row)
    slug = "".join(c if c.isalnum() else "-" for c in row.name)
    res, _truth, path = _run(row, out_dir / f"{slug}.mcap", (spec,), seed)
    final = getattr(res, "final_mode", None) or res.metrics["final_mode"]
    return judge(row, path, final, nominal[key])


def _run(row: Row, out: Path, faults: Sequence[str], seed: int):
    req = RunRequest(scenario=row.scenario, duration_s=DURATION_S[row.scenario], seed=seed,
                     out=out, overrides=row.overrides, faults=tuple(faults))
    res = run_scenario(req)
    s = load_series(res.log_path, [TRUTH_TOPIC])
    return res, s.field(TRUTH_TOPIC, "legs.*.plate_pose"), res.log_path


def judge(row: Row, log: Path, final_mode: str, nominal_plates: np.ndarray) -> Result:
    """Everything in the table, from one faulted log and the fault-free plate poses."""
    period_ns = load_profile("hardware").period_ns
    onset_ns = round(row.onset_s * 1e9)
    from tools.logtools.reader import open_log

    with open_log(log) as lg:
        have = set(lg.topics())
    can_topics = [f"/can/leg{i}" for i in range(4) if f"/can/leg{i}" in have]
    s = load_series(log, [TRUTH_TOPIC, MODE_TOPIC, FAULTS_TOPIC, *can_topics])
    ticks = _commands_per_tick(s, can_topics, period_ns)
    onset_tick = -(-onset_ns // period_ns)
    brake_ticks = sorted(k for (_b, k), e in ticks.items() if e[0] and k >= onset_tick)
    detected = brake_ticks[0] - onset_tick if brake_ticks else -1
    force_after = sum(1 for (_b, k), e in ticks.items() if e[2] and k >= onset_tick)
    invalid_used = _invalid_used(s, ticks, period_ns)
    max_dev, att = _deviations(s, nominal_plates, onset_ns, robot=row.scenario == ROBOT)
    if row.expect == "inactive":
        # BRAKE is what STANDBY sends anyway: caught = never commanded FORCE with the node lost
        detected = 0 if force_after == 0 else -1
    if row.expect == "detect":
        ok = detected >= 0 and invalid_used == 0
    elif row.expect == "inactive":
        ok = force_after == 0
    else:
        ok = final_mode == "ACTIVE" and max_dev <= row.tolerance_mm and invalid_used == 0
    return Result(row.name, row_spec(row), row.scenario, row.expect, detected,
                  _reaction(s, onset_ns), final_mode, max_dev, att, invalid_used, force_after, ok)


def _commands_per_tick(s: LogSeries, can_topics: Sequence[str],
                       period_ns: int) -> dict[tuple[str, int], list]:
    """(bus, tick) -> [any BRAKE, the force commands, any FORCE] of the RPDOs the firmware sent."""
    protocol = load_protocol()
    rpdo = {protocol.node_message(n, "RPDO").frame_id: protocol.node_message(n, "RPDO")
            for n in protocol.cylinders}
    ticks: dict[tuple[str, int], list] = {}
    for topic in can_topics:
        for m in s.messages(topic):
            if m["dir"] != "tx" or m["id"] not in rpdo:
                continue
            mode, force = rpdo[m["id"]].decode_payload(bytes.fromhex(m["data"]))[0]
            e = ticks.setdefault((m["bus"], m["t_ns"] // period_ns), [False, [], False])
            e[0] |= int(mode) == 0
            e[1].append(force)
            e[2] |= int(mode) == 1
    return ticks


def _invalid_used(s: LogSeries, ticks: dict[tuple[str, int], list], period_ns: int) -> int:
    """Polls with an invalid reading (a /faults `frame` event) after which the FORCE commands of
    its bus changed: a controller ran on it."""
    used = 0
    for t, m in zip(s.t_ns(FAULTS_TOPIC), s.messages(FAULTS_TOPIC), strict=True):
        if m["event"] != "frame":
            continue
        bus = m["target"].split(".")[0]
        k = int(t) // period_ns
        now, prev = ticks.get((bus, k)), ticks.get((bus, k - 1))
        if now and prev and now[2] and now[1] != prev[1]:
            used += 1
    return used


def _reaction(s: LogSeries, onset_ns: int) -> str:
    """The reason of the firmware's first FAULT/SAFE transition at or after onset ("" if none)."""
    for t, m in zip(s.t_ns(MODE_TOPIC), s.messages(MODE_TOPIC), strict=True):
        if t >= onset_ns and m["mode"] in ("FAULT", "SAFE"):
            return m["reason"]
    return ""


def _deviations(s: LogSeries, nominal_plates: np.ndarray, onset_ns: int,
                robot: bool) -> tuple[float, float]:
    """(max plate deviation from the fault-free run, mm; max body |roll|, |pitch|, deg, NaN on
    the rig) after onset."""
    after = s.t_ns(TRUTH_TOPIC) >= onset_ns
    plates = s.field(TRUTH_TOPIC, "legs.*.plate_pose")
    n = min(len(plates), len(nominal_plates))
    p = plates[:n].reshape(n, -1, 6)[:, :, :3]
    q = nominal_plates[:n].reshape(n, -1, 6)[:, :, :3]
    dev = np.linalg.norm(p - q, axis=2).max(axis=1)[after[:n]]
    max_dev = float(dev.max() * 1e3) if dev.size else 0.0
    att = math.nan
    if robot:
        body = s.field(TRUTH_TOPIC, "body_pose")[after]
        att = float(np.degrees(np.abs(body[:, 3:5]).max())) if body.size else 0.0
    return max_dev, att


def run_matrix(out_dir: Path, rows: Sequence[Row] = ROWS, seed: int = 1,
               progress: Callable[[Result], None] | None = None) -> list[Result]:
    nominal: dict[str, np.ndarray] = {}
    out = []
    for row in rows:
        r = run_row(row, out_dir, nominal, seed)
        out.append(r)
        if progress is not None:
            progress(r)
    return out


HEADER = ("fault", "detected", "reaction", "state", "plate dev mm", "body att deg",
          "invalid used", "verdict")


def table_lines(results: Sequence[Result]) -> list[str]:
    rows = [HEADER]
    for r in results:
        det = f"{r.detected_cycles} cyc" if r.detected_cycles >= 0 else "never"
        att = "-" if math.isnan(r.max_body_attitude_deg) else f"{r.max_body_attitude_deg:.2f}"
        rows.append((r.name, det, (r.reaction or "-")[:48], r.state,
                     f"{r.max_plate_dev_mm:.1f}", att, str(r.invalid_used),
                     "ok" if r.passed else "RED"))
    w = [max(len(x[i]) for x in rows) for i in range(len(HEADER))]
    return ["  ".join(c.ljust(w[i]) for i, c in enumerate(x)).rstrip() for x in rows]


def plot_matrix(results: Sequence[Result], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [r.name for r in results]
    y = np.arange(len(results))
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 0.32 * len(results) + 1.5), sharey=True)
    cyc = [r.detected_cycles if r.detected_cycles >= 0 else 0 for r in results]
    colors = ["tab:green" if r.passed else "tab:red" for r in results]
    a.barh(y, cyc, color=colors)
    for i, r in enumerate(results):
        if r.detected_cycles < 0:
            a.text(0.1, i, "never", va="center", color="tab:red")
    a.set_yticks(y, names)
    a.invert_yaxis()
    a.set_xlabel("detected after [control cycles]")
    b.barh(y, [max(r.max_plate_dev_mm, 1e-3) for r in results], color=colors)
    b.set_xscale("log")
    b.set_xlabel("max plate deviation after onset [mm] (vs fault-free run)")
    fig.suptitle("wheelleg fault matrix (green: expectation met, red: not)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
