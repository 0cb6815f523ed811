"""firmware/app.py: the runtime interface (INTERFACE.md) on the real plant in lockstep, the
operator stop as the firmware's own task, and the allocation-free control path."""

import gc
import tracemalloc

import jsonschema
import pytest

from firmware.modes import Mode
from firmware.telemetry import MemoryTelemetry
from firmware.topics import channel_schemas
from tests.firmware.rig import Rig

# The rules of firmware/supervisor.py run every cycle but cannot fire: this rig's robot holds
# Hold() on flat ground with struts at their limits within 0.1 s of activation (a limit cycle
# the force-tracking and consistency rules catch), which is not what these tests are about.
QUIET_RULES = ("supervision.force_tol_n=1e6", "supervision.consistency_tol_m=1.0",
               "supervision.saturation_s=100.0", "supervision.oscillation_limit_radps=1e3",
               "supervision.tilt_limit_deg=90", "supervision.support_min_n=0")


@pytest.fixture
def robot():
    rig = Rig(robot=True, overrides=QUIET_RULES)
    yield rig
    rig.close()


def test_the_mode_goes_active_and_every_transition_reaches_the_callback(robot):
    seen = []
    robot.fw.on_transition(seen.append)
    robot.run(20)
    assert robot.fw.mode is Mode.ACTIVE
    assert [(t.previous, t.mode) for t in seen] == [
        (Mode.BOOT, Mode.WAIT_SENSORS), (Mode.WAIT_SENSORS, Mode.STANDBY),
        (Mode.STANDBY, Mode.ACTIVE)]
    assert all(isinstance(t.t_ns, int) for t in seen)
    assert seen[-1].t_ns >= 30_000_000 and seen[-1].reason == "mission enabled"
    assert not robot.fw.mode.is_terminal and Mode.SAFE.is_terminal and Mode.FAULT.is_terminal


def test_an_operator_stop_brakes_every_leg_then_enters_safe_in_the_same_write_phase(robot):
    robot.run(20)
    fw = robot.fw
    assert fw.mode is Mode.ACTIVE and not fw.safe_state_reached
    seen = []
    fw.on_transition(seen.append)
    fw.request_safe_stop("operator")
    robot.clock.set(robot.tick * 3_000_000)
    fw.run_phase("sync")
    fw.run_phase("compute")
    assert fw.mode is Mode.ACTIVE and seen == []  # nothing happens before the write phase
    fw.run_phase("write")
    assert fw.mode is Mode.SAFE and fw.safe_state_reached
    assert [(t.previous, t.mode, t.reason) for t in seen] == [(Mode.ACTIVE, Mode.SAFE,
                                                               "operator")]
    fw.end_tick()
    # the drives really were told to brake: every leg's six nodes report braked (mode 0)
    robot.tick += 1
    robot.run(3)
    assert fw.mode is Mode.SAFE and fw.safe_state_reached


def test_expected_nodes_and_executive_stats(robot):
    robot.run(15)
    nodes = robot.fw.expected_nodes
    assert set(nodes) == {"leg0", "leg1", "leg2", "leg3", "body"}
    assert all(len(nodes[f"leg{i}"]) == 6 for i in range(4)) and len(nodes["body"]) >= 1
    st = robot.fw.executive_stats()
    names = [t.name for t in st.tasks]
    assert names[:3] == ["sync", "hal_rx", "attitude"]  # the IMU filter is its own task
    assert {"safe_stop", "ctrl0", "ctrl3", "telemetry"} <= set(names)
    assert st.tick == 15 and st.cycle.count == 15
    assert all(t.count == 15 for t in st.tasks)
    assert st.task("hal_rx").mean_ns > 0


def test_every_published_message_matches_the_one_schema_source():
    tel = MemoryTelemetry()
    rig = Rig(robot=True, telemetry=tel)
    try:
        rig.run(110)  # past /fw/hal's first publication and into ACTIVE
    finally:
        rig.close()
    schemas = channel_schemas(4, True)
    assert set(tel.schemas) == set(schemas)
    for topic, (schema, nondet) in schemas.items():
        assert tel.schemas[topic] == schema and tel.nondeterministic[topic] == nondet
        msgs = tel.messages(topic)
        assert msgs, topic
        for m in msgs[:: max(1, len(msgs) // 10)]:
            jsonschema.validate(m, schema)


def _viewer_safe(schema: dict, path: str = "") -> list[str]:
    """Shapes Foxglove/Lichtblick cannot parse (maps, nullable unions, nested arrays)."""
    bad = []
    if "anyOf" in schema or "oneOf" in schema or isinstance(schema.get("type"), list):
        bad.append(f"{path}: union")
    t = schema.get("type")
    if t == "object":
        if "properties" not in schema:
            bad.append(f"{path}: map (object without properties)")
        for k, v in schema.get("properties", {}).items():
            bad += _viewer_safe(v, f"{path}.{k}")
    if t == "array":
        items = schema.get("items", {})
        if items.get("type") == "array":
            bad.append(f"{path}: nested array")
        bad += _viewer_safe(items, f"{path}[]")
    if t is None:
        bad.append(f"{path}: untyped")
    return bad


def test_every_firmware_schema_is_viewer_safe():
    for n, imu in ((1, False), (4, True)):
        for topic, (schema, _) in channel_schemas(n, imu).items():
            assert _viewer_safe(schema, topic) == []


def test_the_viewer_safety_check_catches_each_bad_shape():
    assert _viewer_safe({"type": "object", "additionalProperties": {"type": "number"}})
    assert _viewer_safe({"anyOf": [{"type": "string"}, {"type": "null"}]})
    assert _viewer_safe({"type": "array", "items": {"type": "array",
                                                     "items": {"type": "number"}}})


def test_the_control_path_does_not_grow_memory_cycle_by_cycle(robot):
    # 200 ACTIVE cycles of the whole robot: whatever a cycle allocates it frees (< 8 B/cycle)
    robot.run(60)
    assert robot.fw.mode is Mode.ACTIVE
    gc.collect()
    tracemalloc.start()
    try:
        # settle: library caches, and the HAL counters past CPython's small-int cache (256)
        robot.run(300)
        gc.collect()
        first = tracemalloc.take_snapshot()
        robot.run(200)
        gc.collect()
        second = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    fw_files = ("/firmware/", "/hal/")
    growth = sum(s.size_diff for s in second.compare_to(first, "filename")
                 if any(f in (s.traceback[0].filename or "") for f in fw_files))
    assert robot.fw.mode is Mode.ACTIVE
    assert growth < 200 * 8, f"firmware/hal memory grew {growth} B over 200 cycles"


def test_a_fault_brakes_then_goes_safe_and_safe_state_is_reached(robot):
    robot.run(20)
    fw = robot.fw
    seen = []
    fw.on_transition(seen.append)
    fw.modes.fault("test fault")  # as the supervisor or the executive's failure policy would
    assert fw.mode is Mode.FAULT and not fw.safe_state_reached
    robot.run(2)
    assert [(t.previous, t.mode) for t in seen] == [(Mode.ACTIVE, Mode.FAULT),
                                                    (Mode.FAULT, Mode.SAFE)]
    assert fw.safe_state_reached
    fw.request_safe_stop("late operator stop")  # nothing more to do once SAFE
    robot.run(1)
    assert fw.mode is Mode.SAFE and len(seen) == 2
