"""`--live`: a WebSocket client receives and decodes messages of every channel of a run."""

from __future__ import annotations

import asyncio
import base64
import json
import struct
import threading

import pytest

from tools.lockstep_runner import RunRequest, run_scenario
from tools.logtools.protobuf import decoder
from tools.logtools.reader import open_log

websockets = pytest.importorskip("websockets")
SUBPROTOCOL = "foxglove.sdk.v1"  # what the foxglove SDK server speaks


async def _client(port_box: dict, got: dict, channels: dict, done: threading.Event) -> None:
    while "port" not in port_box:
        await asyncio.sleep(0.01)
    url = f"ws://127.0.0.1:{port_box['port']}"
    for _ in range(200):
        try:
            ws = await websockets.connect(url, subprotocols=[SUBPROTOCOL], max_size=None)
            break
        except OSError:
            await asyncio.sleep(0.02)
    sub_of: dict[int, int] = {}
    async with ws:
        while True:
            try:
                raw = await asyncio.wait_for(ws.recv(), 0.5)
            except TimeoutError:
                if done.is_set():
                    return
                continue
            except websockets.ConnectionClosed:
                return
            if isinstance(raw, str):
                op = json.loads(raw)
                if op.get("op") == "status" and "Unknown channel ID" in op.get("message", ""):
                    # the SDK advertises a channel created while a client is connected a moment
                    # before it accepts subscriptions to it: subscribe again, as a viewer would
                    cid = int(op["message"].rsplit(":", 1)[1])
                    await asyncio.sleep(0.05)
                    sid = len(sub_of) + 1
                    sub_of[sid] = cid
                    await ws.send(json.dumps(
                        {"op": "subscribe", "subscriptions": [{"id": sid, "channelId": cid}]}))
                if op.get("op") == "advertise":
                    subs = []
                    for ch in op["channels"]:
                        sid = len(sub_of) + 1
                        sub_of[sid] = ch["id"]
                        channels[ch["id"]] = ch
                        subs.append({"id": sid, "channelId": ch["id"]})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                continue
            if raw[0] == 1:  # message data: opcode, subscription id, log time, payload
                sid, t = struct.unpack_from("<IQ", raw, 1)
                ch = channels[sub_of[sid]]
                payload = raw[13:]
                if ch["encoding"] == "json":
                    msg = json.loads(payload)
                else:
                    data = base64.b64decode(ch["schema"])  # protobuf: the descriptor set
                    msg = decoder(ch["schemaName"], data)(bytes(payload))
                got.setdefault(ch["topic"], []).append((t, msg))


def test_live_client_receives_every_channel(tmp_path, monkeypatch):
    import tools.foxglove.live as live_mod

    port_box: dict = {}
    real = live_mod.LiveView.__init__

    def init(self, port, config=None):
        real(self, port, config)
        port_box["port"] = self.port

    monkeypatch.setattr(live_mod.LiveView, "__init__", init)
    got: dict = {}
    channels: dict = {}
    done = threading.Event()
    th = threading.Thread(
        target=lambda: asyncio.run(_client(port_box, got, channels, done)), daemon=True
    )
    th.start()
    res = run_scenario(RunRequest(scenario="speed-bumps", duration_s=0.3,
                                  out=tmp_path / "live.mcap", live_port=0))
    done.set()
    th.join(10)
    with open_log(res.log_path) as log:
        logged = set(log.topics())
    assert set(got) == logged, sorted(logged - set(got))
    truth = got["/plant/truth"][-1][1]
    assert len(truth["legs"]) == 4
    assert got["/tf/truth"][-1][1]["transforms"][0]["child_frame_id"] == "body"
    # decimated: far fewer CAN frames than the log holds, yet several per channel
    assert 3 <= len(got["/can/leg0"]) < 100


def test_bad_live_port_is_one_line(tmp_path, capsys):
    from tools.cli import main

    out = tmp_path / "x.mcap"
    assert main(["run", "leg-bezier", "--duration", "0.01", "--out", str(out), "--live",
                 "--live-port", "70000"]) == 2
    assert "--live-port 70000" in capsys.readouterr().err
    assert not out.exists()


def test_a_busy_live_port_is_one_line_and_no_log(tmp_path, capsys):
    import socket

    from tools.cli import main

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        out = tmp_path / "x.mcap"
        assert main(["run", "leg-bezier", "--duration", "0.01", "--out", str(out), "--live",
                     "--live-port", str(port)]) == 2
    assert f"--live-port {port}: cannot serve" in capsys.readouterr().err
    assert not out.exists()
