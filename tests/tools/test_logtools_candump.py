"""`wheelleg log candump`: the export decodes with cantools into the values that were encoded."""

from __future__ import annotations

import io
import subprocess
import sys
from pathlib import Path

import cantools
import pytest
from cantools.logreader import Parser

from tools.cli import main
from tools.logtools.candump import format_frame
from tools.recorder import Recorder

DBC = '''VERSION ""

NS_ :

BS_:

BU_: FW LEG0

BO_ 385 StrutSensor: 8 LEG0
 SG_ length_um : 0|32@1+ (1,0) [0|4294967295] "um" FW
 SG_ force : 32|16@1- (0.1,0) [-3276.8|3276.7] "N" FW
 SG_ seq : 48|8@1+ (1,0) [0|255] "" FW

BO_ 513 StrutCommand: 4 FW
 SG_ force_cmd : 0|16@1- (0.5,0) [-16384|16383.5] "N" LEG0
 SG_ mode : 16|8@1+ (1,0) [0|255] "" LEG0

BO_ 2566848513 Diag: 2 LEG0
 SG_ code : 0|16@1+ (1,0) [0|65535] "" FW
'''


def _db(tmp_path):
    path = tmp_path / "test.dbc"
    path.write_text(DBC)
    return path, cantools.database.load_file(str(path))


def _record(tmp_path, db):
    sensor, command, diag = (db.get_message_by_name(n) for n in ("StrutSensor", "StrutCommand",
                                                                "Diag"))
    sent = []
    log = tmp_path / "can.mcap"
    with Recorder(log, metadata={"scenario": "can"}) as rec:
        for k in range(20):
            t = 1_000_000_000 + k * 3_000_000
            for bus in ("leg0", "leg1"):
                v = {"length_um": 1_050_000 + 37 * k, "force": round(-12.5 + k, 1), "seq": k}
                rec.frame(bus, t + 1000, sensor.frame_id, sensor.encode(v), "rx")
                sent.append((bus, t + 1000, "StrutSensor", v, "rx"))
                c = {"force_cmd": 100.5 - k, "mode": k % 3}
                rec.frame(bus, t + 250_000, command.frame_id, command.encode(c), "tx")
                sent.append((bus, t + 250_000, "StrutCommand", c, "tx"))
            if k % 5 == 0:
                rec.frame("body", t + 10, diag.frame_id, diag.encode({"code": 0xBEEF - k}), "rx")
                sent.append(("body", t + 10, "Diag", {"code": 0xBEEF - k}, "rx"))
    return log, sorted(sent, key=lambda s: s[1])


def test_candump_export_decodes_with_cantools_into_the_encoded_values(tmp_path, capsys):
    _, db = _db(tmp_path)
    log, sent = _record(tmp_path, db)
    out = tmp_path / "can.log"
    assert main(["log", "candump", str(log), "-o", str(out)]) == 0
    assert f"{len(sent)} frames" in capsys.readouterr().out
    text = out.read_text()
    frames = list(Parser(io.StringIO(text)))
    assert len(frames) == len(sent)
    times = [f.timestamp.timestamp() for f in frames]
    assert times == sorted(times)  # merged across buses in time order
    for frame, (bus, t_ns, name, values, _) in zip(frames, sent, strict=True):
        msg = db.get_message_by_frame_id(frame.frame_id)
        assert (frame.channel, msg.name) == (bus, name)
        assert frame.is_extended_frame == (name == "Diag")
        assert round(frame.timestamp.timestamp() * 1e6) == t_ns // 1000
        decoded = db.decode_message(frame.frame_id, frame.data)
        assert decoded == pytest.approx(values)
    first = text.splitlines()[0]
    assert first == "(1.000000) body 18FF0001#EFBE"  # 8-digit extended id, upper-case hex


def test_direction_and_bus_filters(tmp_path, capsys):
    _, db = _db(tmp_path)
    log, sent = _record(tmp_path, db)
    assert main(["log", "candump", str(log), "--direction", "tx", "--bus", "leg1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == sum(1 for s in sent if s[4] == "tx" and s[0] == "leg1")
    assert all(" leg1 201#" in line for line in lines)
    assert main(["log", "candump", str(log), "--bus", "leg7"]) == 2
    assert "no bus 'leg7'" in capsys.readouterr().err


def test_cantools_decode_command_reads_the_export(tmp_path):
    dbc, db = _db(tmp_path)
    log, sent = _record(tmp_path, db)
    out = tmp_path / "can.log"
    assert main(["log", "candump", str(log), "-o", str(out)]) == 0
    res = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", str(dbc)],
                         stdin=out.open(), capture_output=True, text=True, timeout=60, check=True)
    lines = res.stdout.splitlines()
    assert len(lines) == len(sent)
    assert "StrutSensor(length_um: 1050000 um, force: -12.5 N, seq: 0)" in res.stdout


def test_format_frame_pads_standard_ids_to_three_digits():
    assert format_frame(1_700_000_000_123_456_789, "leg0", 0x181, "0011aabb") == (
        "(1700000000.123456) leg0 181#0011AABB"
    )
    assert format_frame(3_000_000, "leg2", 0x80, "") == "(0.003000) leg2 080#"


@pytest.mark.skipif(not (Path(__file__).resolve().parents[2] / "hal" / "wheelleg.dbc").exists(),
                    reason="hal/wheelleg.dbc not written yet")
def test_export_decodes_against_the_project_dbc(tmp_path):
    db = cantools.database.load_file(
        str(Path(__file__).resolve().parents[2] / "hal" / "wheelleg.dbc"))
    log = tmp_path / "dbc.mcap"
    sent = []
    with Recorder(log, metadata={}) as rec:
        for i, msg in enumerate(m for m in db.messages if not m.is_container):
            values = {s.name: (s.minimum if s.minimum is not None else 0) for s in msg.signals}
            try:
                data = msg.encode(values, strict=False)
            except (cantools.database.EncodeError, KeyError, ValueError):
                continue  # multiplexed messages need their selector: not this test's subject
            rec.frame("leg0", 1000 * (i + 1), msg.frame_id, data, "tx")
            sent.append((msg.frame_id, data))
    assert len(sent) >= len(db.messages) // 2
    out = tmp_path / "dbc.log"
    assert main(["log", "candump", str(log), "-o", str(out)]) == 0
    frames = list(Parser(out.open()))
    assert [(f.frame_id, f.data) for f in frames] == sent
    for f in frames:
        db.decode_message(f.frame_id, f.data)
