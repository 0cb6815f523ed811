"""`wheelleg deploy` and the real-time runtime (tools/realtime_*.py, tools/bus_config.py,
tools/deployment.py, tools/commands/deploy.py).

Unit tests run the runner in-process against fake nodes on python-can virtual buses. The slow
tests run `plant-serve` and `deploy` as two processes on loopback, as CI does.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from firmware.modes import Mode, Transition
from hal.codec import load_protocol
from hal.tx import MODE_BRAKE, MODE_FORCE, Actuator, SyncSender
from tools.benchmarks.realtime import FakeNodes
from tools.bus_config import bus_specs, parse_bus_spec
from tools.cli import main
from tools.errors import UsageError
from tools.logtools.reader import open_log
from tools.realtime_bus import RtBus
from tools.realtime_log import DeferredLog
from tools.realtime_runner import RealtimeRunner, RtOptions

REPO = Path(__file__).resolve().parents[2]
PROTOCOL = load_protocol()
T = 3_000_000


# -- bus configuration -----------------------------------------------------------------------
def test_socketcand_spec_takes_host_port_and_defaults_the_channel_to_the_bus_name():
    s = parse_bus_spec("leg0=socketcand:127.0.0.1:29536")
    assert (s.interface, s.channel, s.options["host"], s.options["port"]) == (
        "socketcand", "leg0", "127.0.0.1", 29536)
    assert parse_bus_spec("leg1=socketcand:127.0.0.1:1234/can7").channel == "can7"


def test_generic_spec_takes_an_optional_bitrate():
    assert parse_bus_spec("leg0=socketcan:can0") .bitrate is None
    s = parse_bus_spec("body=pcan:PCAN_USBBUS1:500000")
    assert (s.interface, s.channel, s.bitrate) == ("pcan", "PCAN_USBBUS1", 500000)


@pytest.mark.parametrize("text, words", [
    ("leg0=nosuchbus:can0", "unknown python-can interface 'nosuchbus'"),
    ("leg9=socketcan:can0", "unknown bus 'leg9'"),
    ("leg0=socketcand:127.0.0.1", "HOST:PORT"),
    ("leg0", "expected NAME=INTERFACE:CHANNEL"),
])
def test_bad_bus_specs_are_refused_naming_the_problem(text, words):
    with pytest.raises(UsageError, match=words):
        parse_bus_spec(text)


def test_an_interface_that_does_not_exist_is_one_line_and_exit_2(capsys):
    assert main(["deploy", "--bus", "leg0=nosuchbus:can0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("wheelleg deploy: error: --bus leg0=nosuchbus:can0: unknown python-can")
    assert err.count("\n") == 1 and "Traceback" not in err


def test_no_server_at_the_address_is_one_line_not_ten_seconds_of_retries(capsys):
    t0 = time.monotonic()
    assert main(["deploy", "--bus", "leg0=socketcand:127.0.0.1:1", "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "cannot connect" in err and err.count("\n") == 1
    assert time.monotonic() - t0 < 8  # not python-can's 10 s retry loop


def test_can_config_sections_are_buses_with_shared_defaults(tmp_path):
    ini = tmp_path / "can.ini"
    ini.write_text("[default]\ninterface = socketcan\nbitrate = 1000000\n"
                   "[leg0]\nchannel = can0\n[leg1]\nchannel = 1\nbitrate = 500000\n")
    specs = bus_specs([], ini, ("leg0", "leg1"))
    assert specs["leg0"].channel == "can0" and specs["leg0"].bitrate == 1_000_000
    assert specs["leg1"].channel == "1" and specs["leg1"].bitrate == 500_000


def test_interface_specific_keys_pass_through_from_the_file_and_the_spec(tmp_path):
    ini = tmp_path / "can.ini"
    ini.write_text("[leg0]\ninterface = kvaser\nchannel = 0\nserial = 12345\n"
                   "receive_own_messages = true\n")
    s = bus_specs([], ini, ("leg0",))["leg0"]
    assert (s.interface, s.channel) == ("kvaser", "0")
    assert s.options == {"serial": 12345, "receive_own_messages": True}
    s = parse_bus_spec("leg0=slcan:/dev/ttyACM0:500000,tty_baudrate=115200,app_name=x")
    assert (s.channel, s.bitrate) == ("/dev/ttyACM0", 500_000)
    assert s.options == {"tty_baudrate": 115200, "app_name": "x"}


def test_the_environment_gives_a_bus_when_no_bus_flag_does(tmp_path, monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE_leg0", "socketcan")
    monkeypatch.setenv("CAN_CHANNEL_leg0", "vcan3")
    monkeypatch.setenv("CAN_BITRATE_leg0", "250000")
    empty = tmp_path / "empty.ini"  # not the machine's own ~/can.conf
    empty.write_text("")
    s = bus_specs([], empty, ("leg0",))["leg0"]
    assert (s.interface, s.channel, s.bitrate) == ("socketcan", "vcan3", 250_000)
    assert bus_specs(["leg0=virtual:x"], None, ("leg0",))["leg0"].interface == "virtual"


def test_a_bus_found_nowhere_says_where_it_can_be_given(tmp_path):
    empty = tmp_path / "empty.ini"
    empty.write_text("")
    with pytest.raises(UsageError, match=r"no bus given for leg0: add --bus leg0="):
        bus_specs([], empty, ("leg0",))


@pytest.mark.parametrize("body, words", [
    ("[leg7]\ninterface = socketcan\nchannel = can0\n", r"section \[leg7\] is not a bus"),
    ("[leg0]\ninterface = socketcand\nport = 5\n", "socketcand needs host and port"),
    ("[leg0]\ninterface = socketcan\nchannel = can0\nbitrate = fast\n", "bitrate"),
    ("[leg0]\ninterface = nosuch\nchannel = can0\n", "nosuch"),
])
def test_can_config_mistakes_name_file_and_key(tmp_path, body, words):
    ini = tmp_path / "can.ini"
    ini.write_text(body)
    with pytest.raises(Exception, match=words) as e:
        bus_specs([], ini, ("leg0",))
    assert str(ini) in str(e.value)


def test_paper_sim_scenarios_are_refused_as_not_deployable(capsys):
    assert main(["deploy", "--scenario", "leg-step", "--bus", "leg0=virtual:x"]) == 2
    assert "not deployable" in capsys.readouterr().err


# -- the runner against fake firmware/nodes --------------------------------------------------
class FakeFirmware:
    """The runtime interface over sync → six FORCE (ACTIVE) or BRAKE commands per leg; the safe
    stop goes to SAFE in the next compute phase; optionally one slow compute phase."""

    def __init__(self, buses, clock, log, slow_tick: int | None = None, slow_ns: int = 0):
        self.buses, self.clock, self.log = buses, clock, log
        self.mode = Mode.ACTIVE
        self.sync = SyncSender(PROTOCOL)
        self.acts = [Actuator(PROTOCOL) for _ in buses]
        self.tick = 0
        self.sync_times: list[int] = []
        self.stop_reason = None
        self.polled = 0
        self.skipped = 0
        self.safe_state_reached = False
        self._callbacks = []
        self._slow = (slow_tick, slow_ns)
        self.expected_nodes = {"leg0": tuple(n.node_id for n in PROTOCOL.cylinders)}

    def on_transition(self, cb) -> None:
        self._callbacks.append(cb)

    def run_phase(self, phase: str) -> None:
        now = self.clock.now_ns()
        if phase == "sync":
            self.sync_times.append(now)
            for b in self.buses.values():
                self.sync.send(b, now)
        elif phase == "compute":
            for b in self.buses.values():
                while b.recv() is not None:
                    self.polled += 1
            if self.tick == self._slow[0]:
                end = now + self._slow[1]
                while self.clock.now_ns() < end:
                    pass
            if self.stop_reason is not None and self.mode is Mode.ACTIVE:
                self.mode = Mode.SAFE
                for cb in self._callbacks:
                    cb(Transition(now, Mode.ACTIVE, Mode.SAFE, self.stop_reason))
        else:
            mode = MODE_FORCE if self.mode is Mode.ACTIVE else MODE_BRAKE
            for act, b in zip(self.acts, self.buses.values(), strict=True):
                act.write(b, np.zeros(6), mode, now)
            self.safe_state_reached = self.mode is Mode.SAFE

    def end_tick(self) -> None:
        self.tick += 1

    def request_safe_stop(self, reason: str) -> None:
        self.stop_reason = reason

    def skip_ticks(self, n: int) -> None:
        self.skipped += n


TPDO = [PROTOCOL.node_message(n, "TPDO").frame_id for n in PROTOCOL.cylinders]
RPDO = {PROTOCOL.node_message(n, "RPDO").frame_id: PROTOCOL.node_message(n, "RPDO")
        for n in PROTOCOL.cylinders}


def _rig(n_cycles: int, **fw_kw):
    from firmware.clock import MonotonicClock

    nodes = FakeNodes(1)
    clock = MonotonicClock()
    log = DeferredLog(None, 0)
    frames: list[tuple] = []
    buses = {n: RtBus(n, b, clock, TPDO, lambda *a: frames.append(a))
             for n, b in nodes.firmware_side.items()}
    nodes.wrappers = buses  # shut down with the nodes
    fw = FakeFirmware(buses, clock, log, **fw_kw)
    opts = RtOptions(period_ns=T, sensor_window_ns=1_000_000,
                     duration_ns=clock.now_ns() + n_cycles * T, safe_cycles=3)
    lines: list[str] = []
    runner = RealtimeRunner(fw, buses, clock, log, opts, on_sync=nodes.service, say=lines.append)
    return runner, fw, nodes, frames, lines


def test_a_long_cycle_is_an_overrun_and_the_next_deadline_is_skipped_to_not_caught_up():
    # long enough that a loaded machine's start-up and skipped deadlines leave tick 10 in the run
    runner, fw, nodes, _frames, _lines = _rig(400, slow_tick=10, slow_ns=int(2.5 * T))
    try:
        out = runner.run()
    finally:
        nodes.shutdown()
    assert runner.overruns >= 1 and runner.skipped >= 2
    gaps = np.diff(fw.sync_times)
    # never two cycles back to back: after the 2.5 T cycle the next SYNC waits for a future
    # deadline, 3 T after the slow cycle's own (less the slow cycle's SYNC offset in its cycle)
    assert gaps[10] >= 3 * T - 500_000
    assert (runner.lateness[: runner.cycles] >= 0).all()  # a wake-up is never before its deadline
    assert out.figures["skipped_cycles"] == runner.skipped == fw.skipped  # the executive told


def test_the_mission_end_commands_brake_on_every_drive_until_confirmed():
    # 3 s: a loaded machine may skip or stall the first cycles by tenths of a second
    runner, fw, nodes, frames, lines = _rig(1000)
    try:
        out = runner.run()
    finally:
        nodes.shutdown()
    assert out.kind == "complete" and out.exit_status == 0 and out.safe_confirmed
    assert fw.stop_reason.startswith("mission complete")
    assert (nodes.plant.modes == MODE_BRAKE).all()  # what the drives were last told
    modes = [int(RPDO[f[2]].decode_payload(f[3])[0][0]) for f in frames
             if f[4] == "tx" and f[2] in RPDO]
    # force control ran (a loaded machine may skip the first cycles), then 3 confirmed BRAKE cycles
    assert MODE_FORCE in modes[:-18] and modes[-18:] == [MODE_BRAKE] * 18
    assert any("mode ACTIVE -> SAFE" in line for line in lines)


def test_a_signal_stops_safely_with_exit_status_128_plus_the_signal():
    runner, fw, nodes, _frames, _lines = _rig(10_000)
    fw_sync = fw.run_phase

    def sync_then_signal(phase):
        fw_sync(phase)
        if phase == "sync" and fw.tick == 5:
            runner.on_signal(signal.SIGTERM)

    fw.run_phase = sync_then_signal
    try:
        out = runner.run()
    finally:
        nodes.shutdown()
    assert out.kind == "signal" and out.exit_status == 128 + signal.SIGTERM
    assert out.safe_confirmed and fw.tick < 50 and (nodes.plant.modes == MODE_BRAKE).all()


def test_a_failing_send_is_counted_and_ends_the_run_as_a_bus_error():
    runner, _fw, nodes, _frames, _lines = _rig(10_000)
    bus = runner.buses["leg0"]

    class Broken(can.BusABC):
        def __init__(self):
            super().__init__(channel="x")

        def send(self, msg, timeout=None):
            raise can.CanOperationError("Transmit buffer full")

        def _recv_internal(self, timeout):
            return None, False

    good = bus.raw
    bus.raw = Broken()
    try:
        out = runner.run()
    finally:
        bus.raw.shutdown()
        bus.raw = good
        nodes.shutdown()
    assert out.kind == "bus_error" and out.exit_status == 1 and not out.safe_confirmed
    assert "Transmit buffer full" in out.reason and bus.errors > 0


@pytest.mark.parametrize("n_legs", [1, 4])  # four: the benchmark's case (live cells, heartbeats)
def test_the_real_firmware_runs_and_stops_safely_through_its_runtime_interface(n_legs):
    from tools.benchmarks.realtime import run_fake

    fig = run_fake(n_legs, 300, rt=False)  # 0.9 s: hold enabled at 10 ms, then the mission's end
    assert fig["outcome"].startswith("mission complete"), fig["outcome"]
    assert fig["safe_state_confirmed"] and fig["final_mode"] == "SAFE"
    assert fig["buses"]["leg0"]["errors"] == 0 and fig["window_timeouts"] < 30


def test_frames_are_stamped_in_the_firmware_clock_when_read():
    from firmware.clock import MonotonicClock

    clock = MonotonicClock()
    a = can.Bus(interface="virtual", channel="stamp-test", preserve_timestamps=True)
    b = can.Bus(interface="virtual", channel="stamp-test")
    rt = RtBus("leg0", b, clock, [0x181])
    try:
        a.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=b"12345678",
                           timestamp=1e9))  # the interface's own (foreign) clock
        t0 = clock.now_ns()
        assert rt.pump(0.5) == 1
        msg = rt.recv()
        assert t0 <= round(msg.timestamp * 1e9) <= clock.now_ns() and rt.all_in
    finally:
        a.shutdown()
        rt.shutdown()


# -- two processes on loopback ---------------------------------------------------------------
def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "tools.cli", *args]


@pytest.fixture
def plant_serve(tmp_path):
    status = tmp_path / "plant.json"
    proc = subprocess.Popen(_cli("plant-serve", "--port", "0", "--cpu", "0", "--priority", "40",
                                 "--status",
                                 str(status)), cwd=REPO, stdout=subprocess.PIPE, text=True)
    spec = None
    for line in proc.stdout:
        if line.strip().startswith("leg0"):
            spec = line.split("--bus ", 1)[1].strip()
            break
    assert spec is not None, "plant-serve did not print its mapping"

    def read_status() -> dict:
        return json.loads(status.read_text())

    yield proc, spec, read_status
    if proc.poll() is None:
        proc.terminate()
        proc.wait(timeout=10)
    proc.stdout.close()


# A loopback rehearsal shares two cores with pytest and plant-serve (both real-time processes
# over TCP): a scheduling stall of either process (seen in CI: > 30 ms once in a few runs) must
# not read as a dead node, so these runs allow 30 silent cycles (90 ms). The killed-plant test
# keeps the default 3-cycle timeout (history: docs/tuning.md).
TOLERANT = ("--set", "hal.rx.timeout_cycles=30")


def _deploy(spec: str, out: Path, *args: str, tolerant: bool = True) -> subprocess.Popen:
    extra = TOLERANT if tolerant else ()
    return subprocess.Popen(_cli("deploy", "--bus", spec, "--out", str(out), *extra, *args),
                            cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _estimate_error_mm(path: Path) -> tuple[float, float]:
    """Max and RMS |p_estimate - p_ref| (mm) from 0.1 s after ACTIVE until the stop."""
    log = open_log(path)
    modes = [(t, m["mode"]) for _, t, m in log.decoded(["/fw/mode"])]
    t_on = next(t for t, m in modes if m == "ACTIVE") + 100_000_000
    t_off = min([t for t, m in modes if m in ("SAFE", "FAULT")] or [1 << 62])
    est = {t: m["pose"] for _, t, m in log.decoded(["/fw/leg0/estimate"])}
    err = np.array([
        np.linalg.norm(np.subtract(est[t][:3], m["ref"][:3]))
        for _, t, m in log.decoded(["/fw/leg0/control"]) if t_on < t < t_off and t in est
    ])
    assert err.size > 100
    return float(err.max() * 1e3), float(np.sqrt(np.mean(err**2)) * 1e3)


@pytest.mark.slow
def test_deploy_tracks_like_lockstep_logs_jitter_and_leaves_drives_braked(plant_serve, tmp_path):
    _proc, spec, status = plant_serve
    dur = "2.5"
    # the same mission in lockstep first (the reference of "tracks as it should"; not beside the
    # real-time run: two cores)
    # the paper's PI (gravity hold only): with the inverse-dynamics feed-forward (an open-loop
    # force) the real-time error depends on the machine's load (docs/deploy.md, tracking)
    pi = ("--controller", "pi", "--duration", dur, "--set", "pi.accel_feedforward=false")
    sim = subprocess.run(_cli("run", "leg-bezier", *pi, "--out", str(tmp_path / "sim.mcap")),
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert sim.returncode == 0, sim.stderr
    dep = _deploy(spec, tmp_path / "rt.mcap", "--scenario", "leg-bezier", *pi)
    out, err = dep.communicate(timeout=120)
    # on failure, say what both real-time processes saw (modes, lateness, the plant's lag)
    assert dep.returncode == 0, f"{err}\n{out}\nplant-serve status: {status()}"
    assert "safe state (BRAKE) confirmed on leg0" in out
    # Bound: the same firmware in real time differs from lockstep only in timing (the actual
    # SYNC-to-command delay, skipped cycles, the plant server's pacing on this shared 2-core
    # box). Measured 57-111 mm against lockstep's 49 mm across runs (docs/deploy.md): the bound
    # is 3x lockstep; lost frames, a wrong time base or a wrong mission miss it by far.
    rt_max, rt_rms = _estimate_error_mm(tmp_path / "rt.mcap")
    sim_max, sim_rms = _estimate_error_mm(tmp_path / "sim.mcap")
    assert rt_max <= 3.0 * sim_max and rt_rms <= 3.0 * sim_rms, (rt_max, sim_max, status())
    log = open_log(tmp_path / "rt.mcap")
    assert log.run_metadata()["clock_source"] == "monotonic"
    jitter = [m for _, _, m in log.decoded(["/rt/jitter"])]
    assert jitter and {"lateness_p50_ns", "lateness_p99_ns", "lateness_max_ns"} <= set(jitter[-1])
    (summary,) = [m for _, _, m in log.decoded(["/run/summary"])]
    assert summary["outcome"] == "complete" and "overruns_per_10k_cycles" in summary
    assert summary["lateness_p99_us"] >= summary["lateness_p50_us"] >= 0
    assert abs(log.time_range()[0] - time.time_ns()) < 600e9  # wall-clock log times
    drives = status()["drives"]["leg0"]
    assert drives["last_modes"] == [MODE_BRAKE] * 6 and drives["force_frames"] > 0


@pytest.mark.slow
def test_sigterm_to_deploy_leaves_the_plant_receiving_brake(plant_serve, tmp_path):
    _proc, spec, status = plant_serve
    dep = _deploy(spec, tmp_path / "rt.mcap", "--controller", "pi", "--duration", "30")
    for line in dep.stdout:
        if "STANDBY -> ACTIVE" in line:
            break
    time.sleep(0.3)
    dep.send_signal(signal.SIGTERM)
    out, err = dep.communicate(timeout=30)
    assert dep.returncode == 128 + signal.SIGTERM, err
    assert "SIGTERM received" in out and "safe state (BRAKE) confirmed" in out
    time.sleep(0.3)  # the status file is rewritten at 10 Hz
    d = status()["drives"]["leg0"]
    assert d["force_frames"] > 0 and d["last_modes"] == [MODE_BRAKE] * 6
    assert d["brake_frames_since_force"] >= 6 * 5  # --safe-cycles 5 cycles of six RPDOs


@pytest.mark.slow
def test_a_killed_plant_is_detected_as_silent_nodes_and_deploy_stops(plant_serve, tmp_path):
    proc, spec, _status = plant_serve
    dep = _deploy(spec, tmp_path / "rt.mcap", "--controller", "pi", "--duration", "30")
    for line in dep.stdout:
        if "STANDBY -> ACTIVE" in line:
            break
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    _out, err = dep.communicate(timeout=30)
    assert dep.returncode == 1
    last = err.strip().splitlines()[-1]
    assert last.startswith("wheelleg deploy: fault: node timeout: leg0 node 1")
    assert "leg0 node 6" in last and "Traceback" not in err


@pytest.mark.slow
def test_nodes_never_heard_keep_the_firmware_out_of_active(tmp_path):
    from tools.plant_server import SocketcandServer

    srv = SocketcandServer(("leg0",), time.monotonic_ns)  # a bus with nobody on it
    dep = subprocess.Popen(
        _cli("deploy", "--bus", f"leg0=socketcand:{srv.address()}", "--out",
             str(tmp_path / "rt.mcap"), "--set", "supervisor.wait_sensors_timeout_s=0.3",
             "--no-rt"), cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        while dep.poll() is None:
            srv.poll(0.01)
            srv.flush()
    finally:
        srv.close()
    out, err = dep.communicate(timeout=30)
    assert dep.returncode == 1
    assert err.strip().splitlines()[-1].startswith(
        "wheelleg deploy: fault: sensors not heard: leg0 node 1")
    assert "ACTIVE" not in out.replace("final mode", "")


@pytest.mark.slow
def test_dry_run_opens_and_closes_without_sending(plant_serve, tmp_path):
    _proc, spec, status = plant_serve
    res = subprocess.run(_cli("deploy", "--bus", spec, "--dry-run", "--out",
                              str(tmp_path / "x.mcap")), cwd=REPO, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert "0 frames sent" in res.stdout and not (tmp_path / "x.mcap").exists()
    time.sleep(0.3)
    st = status()
    assert st["connections"] >= 1 and st["frames_from_clients"]["leg0"] == 0
