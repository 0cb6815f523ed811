"""`wheelleg log decode IN -o OUT [--only-decoded]`: every CAN frame's signals as plottable topics.

The DBC is the one attached to the log (``wheelleg.dbc``: the protocol the run used), read with
cantools. Each bus and message gets a topic ``/can/<bus>/<MESSAGE>`` (e.g.
``/can/leg0/CYL1_TPDO``) whose JSON message holds the frame's signals in the DBC's physical units
(named in each field's description) plus ``dir`` and ``t_ns``; a frame the DBC cannot decode
(unknown id, short payload) goes to ``/can/<bus>/undecoded`` with its reason. The output also
holds every input channel, metadata and attachment unless ``--only-decoded``.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from tools.errors import LogFileError
from tools.logtools.reader import open_log
from tools.logtools.rewrite import LogWriter
from tools.logtools.schema import integer, number, object_schema, string

HELP = "decode the CAN frames with the log's DBC into one plottable topic per bus and message"
DBC_NAME = "wheelleg.dbc"


def _database(log: Any) -> Any:
    import cantools

    att = {a.name: a for a in log.attachments()}
    if DBC_NAME not in att:
        raise LogFileError(f"{log.path}: no {DBC_NAME} attachment to decode the frames with")
    try:
        return cantools.database.load_string(att[DBC_NAME].data.decode(), database_format="dbc")
    except Exception as e:  # cantools raises its parser's own error types
        raise LogFileError(f"{log.path}: attached {DBC_NAME} does not parse: {e}") from e


def message_schema(msg: Any) -> dict[str, Any]:
    """The JSON Schema of one DBC message's decoded signals (physical values)."""
    fields = {
        s.name: number(s.unit or "", s.comment or f"{msg.name}.{s.name}") for s in msg.signals
    }
    fields["dir"] = string("tx = sent by the firmware, rx = received by it", enum=("tx", "rx"))
    fields["t_ns"] = integer("ns", "bus timestamp (sim time)")
    return object_schema(fields, title=f"{msg.name} (0x{msg.frame_id:X}) decoded")


UNDECODED = object_schema({
    "id": integer("", "CAN identifier", minimum=0), "data": string("payload, hex"),
    "reason": string("why it did not decode"), "t_ns": integer("ns", "bus timestamp"),
}, title="a frame the DBC could not decode")


def decode_log(src: Any, out: Any, only_decoded: bool = False) -> int:
    """Write `out`: the decoded topics (and the input unless `only_decoded`); messages written."""
    with open_log(src) as log:
        db = _database(log)
        by_id = {m.frame_id: m for m in db.messages}
        with LogWriter(out, [log.path]) as w:
            w.copy_extras(log)
            ids: dict[tuple[str, str], int] = {}
            for ch, t, _, data in log.messages():
                if not only_decoded:
                    w.message(w.channel_of(log, ch.id), t, data)
                if not ch.topic.startswith("/can/") or ch.topic.count("/") != 2:
                    continue
                f = json.loads(data)
                msg = by_id.get(f["id"])
                try:
                    if msg is None:
                        raise ValueError("id not in the DBC")
                    signals = msg.decode(bytes.fromhex(f["data"]), decode_choices=False)
                    body = {**{k: float(v) for k, v in signals.items()},
                            "dir": f["dir"], "t_ns": f["t_ns"]}
                    key, schema = (ch.topic, msg.name), message_schema(msg)
                except Exception as e:  # cantools' DecodeError and friends
                    body = {"id": f["id"], "data": f["data"], "reason": str(e)[:120],
                            "t_ns": f["t_ns"]}
                    key, schema = (ch.topic, "undecoded"), UNDECODED
                cid = ids.get(key)
                if cid is None:
                    topic = f"{key[0]}/{key[1]}"
                    cid = ids[key] = w.channel(topic, "json", "wheelleg." + topic.strip("/")
                                               .replace("/", "."), "jsonschema",
                                               json.dumps(schema).encode())
                w.message(cid, t, json.dumps(body, separators=(",", ":")).encode())
            return w.messages


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="IN", help="MCAP log with /can/<bus> channels")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="new log (must not exist)")
    p.add_argument("--only-decoded", action="store_true", help="only the decoded topics")


def run(args: argparse.Namespace) -> int:
    n = decode_log(args.file, args.output, args.only_decoded)
    print(f"{args.output}: {n} messages")
    return 0
