"""`wheelleg replay` of a deploy log: the real-time run replays tick by tick as the firmware saw it.

The fast tests run `tools.deployment.deploy` in-process on python-can virtual buses whose other
end is the benchmark's fake cylinder nodes (answering every SYNC at once); the slow one records a
real `wheelleg deploy` against `wheelleg plant-serve` on loopback and replays it with the CLI.
"""

from __future__ import annotations

import json
import subprocess
import time

import pytest

from tools.assembly import plan_run, route_overrides
from tools.benchmarks.realtime import FakeNodes
from tools.bus_config import BusSpec
from tools.cli import main
from tools.cycle_record import CYCLE_TOPIC
from tools.logtools.reader import open_log
from tools.replay import replay

from .test_deploy import REPO, _cli, plant_serve  # noqa: F401  (the plant-serve fixture)

# a loaded 2-core machine stalls the unpinned runner now and then: not a dead node
TOLERANT = ["hal.rx.timeout_cycles=100", "hal.heartbeat.consumer_timeout_ms=2000"]
STALL_CYCLE, STALL_S = 40, 0.008  # one slow cycle: an overrun, deadlines skipped, in every run


def _deploy_log(path, scenario: str, duration_s: float, overrides=()) -> dict:
    from tools import deployment
    from tools.deployment import DeployOptions, deploy
    from tools.realtime_runner import RealtimeRunner

    nodes = FakeNodes(1)
    nodes.firmware_side["leg0"].shutdown()  # the deploy opens its own end of the channel
    channel = nodes.node_side["leg0"].channel_id

    class ServicedRunner(RealtimeRunner):
        """The fake nodes answer right after each SYNC, and take the last cycle's commands (and
        send the heartbeats due, which wait for those) before the next."""

        def __init__(self, *a, **kw):
            super().__init__(*a, on_sync=self._answer, **kw)

        def _answer(self, now_ns: int) -> None:
            nodes.service(now_ns)

        def _cycle(self, due: int) -> None:
            nodes.service(self.clock.now_ns())
            if self.cycles == STALL_CYCLE:
                time.sleep(STALL_S)  # a stall before the cycle: it wakes late and overruns
            super()._cycle(due)

    plan = plan_run(scenario, "pi", route_overrides([*TOLERANT, *overrides], verb="deploy"),
                    duration_s)
    specs = {"leg0": BusSpec("leg0", "virtual", channel)}
    saved = deployment.RealtimeRunner
    deployment.RealtimeRunner = ServicedRunner
    try:
        _outcome, summary = deploy(plan, specs, DeployOptions(out=path, priority=None),
                                   lambda line: None)
    finally:
        deployment.RealtimeRunner = saved
        nodes.shutdown()
    return summary


@pytest.fixture(scope="module")
def deploy_log(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay-deploy") / "deploy.mcap"
    summary = _deploy_log(out, "leg-bezier", 0.6)
    with open_log(out) as lg:
        modes = [(m["mode"], m["reason"]) for _, _, m in lg.decoded(["/fw/mode"])]
    assert summary["final_mode"] == "SAFE" and summary["skipped_cycles"] > 0, (summary, modes)
    assert "ACTIVE" in [m for m, _ in modes], modes  # the controller ran: commands compared
    return out


def test_a_deploy_log_has_one_cycle_record_per_cycle_with_the_firmware_clock(deploy_log):
    with open_log(deploy_log) as lg:
        meta = lg.run_metadata()
        recs = [m for _, _, m in lg.decoded([CYCLE_TOPIC])]
        (summary,) = [m for _, _, m in lg.decoded(["/run/summary"])]
    assert meta["clock_source"] == "monotonic" and len(recs) == summary["cycles"]
    assert [r["tick"] for r in recs] == list(range(len(recs)))
    # every phase of a cycle read the clock: sync, compute, write and end_tick at least
    assert all(len(r["clock_ns"]) >= 4 for r in recs)
    flat = [t for r in recs for t in r["clock_ns"]]
    assert flat == sorted(flat)  # one monotonic clock, in the order read
    assert any(r["stop"] for r in recs) and sum(r["skipped"] for r in recs) == summary[
        "skipped_cycles"]


def test_a_deploy_log_replays_identically(deploy_log):
    with open_log(deploy_log) as lg:
        (summary,) = [m for _, _, m in lg.decoded(["/run/summary"])]
    r = replay(deploy_log)
    assert r.identical, r.divergence
    assert r.ticks == summary["cycles"] > 20
    assert r.frames_compared == 7 * r.ticks  # SYNC + six RPDOs per cycle
    assert max(r.changes.values()) == 0.0


def test_a_changed_parameter_diverges_in_a_deploy_replay(deploy_log):
    r = replay(deploy_log, ["pi.p_n_per_mm=30"])
    assert not r.identical
    d = r.divergence
    assert d.bus == "leg0" and 0x201 <= d.can_id <= 0x206 and d.logged != d.replayed
    assert max(r.changes.values()) > 1.0


def test_the_cli_replays_a_deploy_log(deploy_log, capsys):
    assert main(["replay", str(deploy_log), "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["identical"]
    assert main(["replay", str(deploy_log), "--set", "pi.p_n_per_mm=30"]) == 1
    assert "first divergence at tick" in capsys.readouterr().out


@pytest.mark.slow
def test_a_deploy_against_plant_serve_replays_identically(plant_serve, tmp_path):  # noqa: F811
    _proc, spec, _status = plant_serve
    out = tmp_path / "rt.mcap"
    dep = subprocess.run(_cli("deploy", "--bus", spec, "--out", str(out), "--scenario",
                              "leg-bezier", "--controller", "pi", "--duration", "1.0",
                              *(a for o in TOLERANT for a in ("--set", o))),
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.exists(), dep.stderr
    rep = subprocess.run(_cli("replay", str(out), "--json"), cwd=REPO, capture_output=True,
                         text=True, timeout=120)
    assert rep.returncode == 0, rep.stdout + rep.stderr
    assert json.loads(rep.stdout.strip().splitlines()[-1])["identical"]
    rep = subprocess.run(_cli("replay", str(out), "--set", "pi.p_n_per_mm=30"), cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert rep.returncode == 1 and "first divergence at tick" in rep.stdout, rep.stdout
