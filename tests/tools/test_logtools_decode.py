"""`log decode` on a real run: the decoded commands are the firmware's commands."""

from __future__ import annotations

import cantools
import numpy as np
import pytest

from hal.codec import load_protocol
from tools.cli import main
from tools.lockstep_runner import RunRequest, run_scenario
from tools.logtools.decode import decode_log
from tools.logtools.reader import open_log
from tools.logtools.series import load_series


@pytest.fixture(scope="module")
def decoded(tmp_path_factory):
    d = tmp_path_factory.mktemp("decode")
    log = run_scenario(RunRequest(scenario="leg-bezier", duration_s=0.6, out=d / "bz.mcap"))
    out = d / "dec.mcap"
    decode_log(log.log_path, out)
    return log.log_path, out


def test_every_frame_is_decoded_into_a_topic_per_bus_and_message(decoded):
    src, out = decoded
    with open_log(src) as a, open_log(out) as b:
        frames = a.statistics.channel_message_counts[a.topics()["/can/leg0"].id]
        counts = b.statistics.channel_message_counts
        dec = {t: counts.get(c.id, 0) for t, c in b.topics().items()
               if t.startswith("/can/leg0/")}
        assert set(a.topics()) < set(b.topics())  # the input is kept
    assert "/can/leg0/undecoded" not in dec
    assert sum(dec.values()) == frames
    assert {"/can/leg0/SYNC", "/can/leg0/CYL1_TPDO", "/can/leg0/CYL6_RPDO"} <= set(dec)


def test_decoded_force_commands_are_the_firmware_commands(decoded):
    _, out = decoded
    db = cantools.database.load_string(load_protocol().dbc_text, database_format="dbc")
    scale = db.get_message_by_name("CYL3_RPDO").get_signal_by_name("force_cmd").scale
    s = load_series(out, ["/can/leg0/CYL3_RPDO", "/fw/leg0/control"])
    cmd_t, cmd = s.t_ns("/fw/leg0/control"), s.field("/fw/leg0/control", "command")[:, 2]
    rx_t = s.field("/can/leg0/CYL3_RPDO", "t_ns")
    force = s.field("/can/leg0/CYL3_RPDO", "force_cmd")
    # each command frame goes out in the cycle the control message was published
    k = np.searchsorted(cmd_t, rx_t, side="right") - 1
    ok = k >= 0
    assert ok.sum() > 100 and np.abs(force[ok]).max() > 10
    np.testing.assert_allclose(force[ok], cmd[k[ok]], atol=scale)


def test_decode_without_a_dbc_is_one_line(tmp_path, capsys, decoded):
    src, _ = decoded
    stripped = tmp_path / "nodbc.mcap"
    assert main(["log", "filter", str(src), "-o", str(stripped)]) == 0
    # filter keeps attachments: drop the DBC by writing a log without attachments
    from tools.logtools.rewrite import LogWriter

    bare = tmp_path / "bare.mcap"
    with open_log(stripped) as log, LogWriter(bare) as w:
        for ch, t, _, data in log.messages(["/can/leg0"]):
            w.message(w.channel_of(log, ch.id), t, data)
    assert main(["log", "decode", str(bare), "-o", str(tmp_path / "x.mcap")]) == 2
    assert "no wheelleg.dbc attachment" in capsys.readouterr().err
    assert not (tmp_path / "x.mcap").exists()
