"""`wheelleg replay`: a recorded run replays bit-identically; a changed parameter is detected."""

from __future__ import annotations

import json

import pytest

from tools.cli import main
from tools.lockstep_runner import RunRequest, run_scenario
from tools.replay import replay


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay") / "bezier.mcap"
    run_scenario(RunRequest(scenario="leg-bezier", duration_s=0.3, out=out))
    return out


@pytest.fixture(scope="module")
def faulted_log(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay") / "faulted.mcap"
    run_scenario(RunRequest(scenario="leg-bezier", duration_s=0.3, out=out, faults=(
        "delay:leg0.2@0.1s+20ms,by=6ms", "drop:leg0.4@0.05s,p=0.2", "babble:leg0@0.2s+10ms")))
    return out


def test_a_recorded_run_replays_bit_identically(log):
    r = replay(log)
    assert r.identical, r.divergence
    assert r.ticks == 100 and r.frames_compared == 100 * 7  # SYNC + six RPDOs per tick
    assert max(r.changes.values()) == 0.0


def test_a_run_with_faults_replays_identically_through_the_same_faults(faulted_log):
    r = replay(faulted_log)
    assert r.identical, r.divergence


def test_a_robot_run_replays_identically(tmp_path):
    # the body bus: IMU samples between ticks reach the next tick's poll, as in lockstep
    out = tmp_path / "robot.mcap"
    run_scenario(RunRequest(scenario="speed-bumps", duration_s=0.4, out=out))
    r = replay(out)
    assert r.identical, r.divergence
    assert r.ticks == 133


def test_a_changed_parameter_is_detected_with_its_size(log):
    r = replay(log, ["gs.gain=0.2"])
    assert not r.identical
    d = r.divergence
    assert d.bus == "leg0" and 0x201 <= d.can_id <= 0x206 and d.logged != d.replayed
    assert d.tick > 3  # the firmware is ACTIVE from 10 ms: BRAKE frames before that are equal
    assert max(r.changes.values()) > 0.05  # more than one force quantum somewhere


def test_cli_exit_status_and_json(log, capsys):
    assert main(["replay", str(log), "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["identical"] and out["ticks"] == 100
    assert main(["replay", str(log), "--set", "mpc.nc=3"]) == 1
    assert "first divergence at tick" in capsys.readouterr().out


@pytest.mark.parametrize("args, what", [
    (["--set", "plant.mass_kg=3"], "open loop"),
    (["--set", "nope.key=1"], "unknown"),
])
def test_bad_input_is_one_line(log, capsys, args, what):
    assert main(["replay", str(log), *args]) == 2
    err = capsys.readouterr().err
    assert what in err and err.count("\n") == 1


def test_not_a_log_is_one_line(tmp_path, capsys):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"not an mcap")
    assert main(["replay", str(p)]) == 2
    assert capsys.readouterr().err.count("\n") == 1
