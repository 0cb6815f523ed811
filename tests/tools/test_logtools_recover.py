"""`wheelleg log recover`: a recording killed with SIGKILL loses at most one flush period."""

from __future__ import annotations

import json
import queue
import signal
import subprocess
import sys
import textwrap
import threading
import time

import pytest

from tools.cli import main
from tools.logtools.reader import open_log
from tools.logtools.synthetic import SyntheticRobot, record_cycles
from tools.recorder import Recorder

PERIOD_NS = 30_000_000  # 10 cycles of 3 ms
CYCLES = 35  # t = 0 .. 102 ms: cadence flushes at 0, 30, 60, 90 ms
META = {"scenario": "killed", "seed": "5"}
ATTACH = [("params.toml", b"nc = 4\n", "text/x-toml")]

SCRIPT = textwrap.dedent(
    """
    import sys, time
    from tools.recorder import Recorder
    from tools.logtools.synthetic import SyntheticRobot, record_cycles
    path, cycles, period = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    rec = Recorder(path, metadata={"scenario": "killed", "seed": "5"},
                   attachments=[("params.toml", b"nc = 4\\n", "text/x-toml")],
                   flush_period_ns=period)
    robot = SyntheticRobot(seed=5)
    for k in range(cycles):
        before = rec.flushes
        record_cycles(rec, robot, 1, start=k)
        if rec.flushes != before:
            print("flush", rec.flushes, flush=True)
    print("blocked", flush=True)
    time.sleep(600)
    """
)


def _read_lines_until(proc, word, timeout_s=30.0):
    # a reader thread: select() on a text pipe misses lines that readline() has already buffered
    q: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [q.put(x) for x in proc.stdout] + [q.put(None)],
                     daemon=True).start()
    lines, deadline = [], time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        try:
            line = q.get(timeout=left)
        except queue.Empty:
            break
        if line is None:
            break
        lines.append(line.strip())
        if line.strip() == word:
            return lines
    proc.kill()
    raise AssertionError(f"recorder script never said {word!r}: {lines} {proc.stderr.read()}")


@pytest.fixture
def killed_log(tmp_path):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", SCRIPT, str(path), str(CYCLES), str(PERIOD_NS)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        lines = _read_lines_until(proc, "blocked")
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert lines == ["flush 1", "flush 2", "flush 3", "flush 4", "blocked"]
    return path


def _reference(tmp_path):
    """The same run, recorded to the end in-process."""
    path = tmp_path / "full.mcap"
    with Recorder(path, metadata=META, attachments=ATTACH, flush_period_ns=PERIOD_NS) as rec:
        robot = SyntheticRobot(seed=5)
        for k in range(CYCLES):
            record_cycles(rec, robot, 1, start=k)
    with open_log(path) as log:
        return [(c.topic, t, s, d) for c, t, s, d in log.messages()]


def test_killed_run_is_recovered_with_at_most_one_flush_period_lost(killed_log, tmp_path, capsys):
    out = tmp_path / "recovered.mcap"
    assert main(["log", "recover", str(killed_log), "-o", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert not report["complete"] and report["lost"]
    assert report["metadata"] == 1 and report["attachments"] == 1

    ref = _reference(tmp_path)
    with open_log(out) as log:
        got = [(c.topic, t, s, d) for c, t, s, d in log.messages()]
        assert log.run_metadata() == META
        (att,) = log.attachments()
        assert (att.name, att.data) == ("params.toml", b"nc = 4\n")
    # everything written before the last cadence boundary (90 ms) survives, byte for byte
    last_boundary = 3 * PERIOD_NS
    assert got == [m for m in ref if m[1] < last_boundary]
    assert report["messages"] == len(got)
    lost_span = max(t for _, t, _, _ in ref) - max(t for _, t, _, _ in got)
    assert lost_span <= PERIOD_NS
    assert main(["log", "doctor", str(out)]) == 0


def test_killed_file_is_refused_by_readers_and_diagnosed_by_doctor(killed_log, capsys):
    assert main(["log", "info", str(killed_log)]) == 2
    err = capsys.readouterr().err
    assert "truncated" in err and "recover" in err and err.count("\n") == 1
    assert main(["log", "doctor", str(killed_log)]) == 2
    cap = capsys.readouterr()
    assert "FAIL  footer" in cap.out and "ok    header" in cap.out
    assert "truncated" in cap.err


def test_recover_of_a_complete_file_keeps_everything(tmp_path, capsys):
    ref = _reference(tmp_path)
    out = tmp_path / "again.mcap"
    assert main(["log", "recover", str(tmp_path / "full.mcap"), "-o", str(out)]) == 0
    assert "the input was complete" in capsys.readouterr().out
    with open_log(out) as log:
        assert [(c.topic, t, s, d) for c, t, s, d in log.messages()] == ref


def test_recover_refuses_to_overwrite_its_input(tmp_path, capsys):
    _reference(tmp_path)
    p = str(tmp_path / "full.mcap")
    assert main(["log", "recover", p, "-o", p]) == 2
    assert "must not be the input" in capsys.readouterr().err
