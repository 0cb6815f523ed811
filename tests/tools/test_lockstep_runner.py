"""tools/lockstep_runner.py: the log's encoding happens after each tick, never inside the
firmware's measured phases, and every message still reaches the log in publish order."""

from __future__ import annotations

from firmware.app import Firmware
from tools.lockstep_runner import RunRequest, run_scenario
from tools.logtools.reader import open_log
from tools.recorder import Recorder


def test_no_message_is_encoded_inside_a_firmware_phase(tmp_path, monkeypatch):
    inside = [False]
    written_inside: list[int] = []
    written = [0]
    run_phase, write = Firmware.run_phase, Recorder.write

    def timed_phase(self, phase):
        inside[0] = True
        try:
            run_phase(self, phase)
        finally:
            inside[0] = False

    def counted_write(self, channel_id, log_time_ns, msg):
        written[0] += 1
        if inside[0]:
            written_inside.append(channel_id)
        write(self, channel_id, log_time_ns, msg)

    monkeypatch.setattr(Firmware, "run_phase", timed_phase)
    monkeypatch.setattr(Recorder, "write", counted_write)
    out = tmp_path / "run.mcap"
    run_scenario(RunRequest("leg-attitude", duration_s=0.2, out=out))
    assert written[0] > 200 and not written_inside, f"{len(written_inside)} written in a phase"
    with open_log(out) as lg:
        execs = [m for _, _, m in lg.decoded(["/fw/executive"])]
        modes = [m["mode"] for _, _, m in lg.decoded(["/fw/mode"])]
    # held until the tick ended, each message as published: ticks in order, every mode change
    assert [m["tick"] for m in execs] == list(range(len(execs))) and len(execs) >= 60
    assert any(t["exec_ns"] > 0 for m in execs for t in m["tasks"])
    assert modes[:3] == ["BOOT", "WAIT_SENSORS", "STANDBY"]
