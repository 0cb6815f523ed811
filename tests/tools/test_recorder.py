"""tools/recorder.py: the log opens with the mcap reader, every message validates, flushes land."""

from __future__ import annotations

import json
import math

import jsonschema
import numpy as np
import pytest
from mcap.opcode import Opcode
from mcap.reader import make_reader

from tools.errors import LogFileError
from tools.logtools.log_format import NONDETERMINISTIC_KEY, encode_message
from tools.logtools.mcap_records import chunk_payload, iter_chunk_messages, parse_chunk
from tools.logtools.scanner import Scanner
from tools.logtools.schema import integer, nested, number, object_schema, string, vector
from tools.logtools.synthetic import SyntheticRobot, record_cycles
from tools.recorder import Recorder, RecorderError

META = {"scenario": "unit", "seed": "7", "overrides": "[]"}


def _record(path, cycles=40, **kw):
    with Recorder(path, metadata=META, attachments=[("params.toml", b"a = 1\n", "text/x-toml")],
                  **kw) as rec:
        n = record_cycles(rec, SyntheticRobot(seed=7), cycles)
    return n


def test_log_opens_with_mcap_reader_and_every_message_validates(tmp_path):
    path = tmp_path / "run.mcap"
    n = _record(path, cycles=40)
    with path.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary.statistics.message_count == n
        validators = {}
        seen = 0
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert channel.message_encoding == "json"
            assert schema.encoding == "jsonschema"
            doc = json.loads(schema.data)
            assert doc["$schema"].endswith("2020-12/schema")
            v = validators.setdefault(channel.id, jsonschema.Draft202012Validator(doc))
            v.validate(json.loads(message.data))
            assert message.log_time == message.publish_time
            seen += 1
        assert seen == n
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta["run"] == META
        (att,) = list(reader.iter_attachments())
        assert (att.name, att.data, att.media_type) == ("params.toml", b"a = 1\n", "text/x-toml")
    topics = {c.topic: c for c in summary.channels.values()}
    assert topics["/fw/leg0/control"].metadata[NONDETERMINISTIC_KEY] == "mpc_solve_time_s"
    assert topics["/can/leg0"].metadata[NONDETERMINISTIC_KEY] == ""
    assert {"/can/leg0", "/can/leg3", "/can/body", "/plant/truth", "/fw/executive"} <= set(topics)


def test_metadata_and_attachments_precede_the_first_chunk(tmp_path):
    path = tmp_path / "run.mcap"
    _record(path, cycles=5)
    ops = [op for _, op, _ in Scanner(path, keep=())]
    first_chunk = ops.index(Opcode.CHUNK)
    assert ops.index(Opcode.METADATA) < first_chunk
    assert ops.index(Opcode.ATTACHMENT) < first_chunk


def test_sequence_counts_each_channel_and_frame_fields_match(tmp_path):
    path = tmp_path / "f.mcap"
    schema = object_schema({"x": number("m")})
    with Recorder(path, metadata={}) as rec:
        cid = rec.channel("/a", schema)
        for k in range(5):
            rec.write(cid, k * 10, {"x": k})
            rec.frame("leg1", k * 10 + 1, 0x181, bytes([k, 0xAB]), "rx")
    with path.open("rb") as fh:
        msgs = [(c.topic, m.sequence, m.log_time, json.loads(m.data))
                for _, c, m in make_reader(fh).iter_messages(log_time_order=False)]
    assert [s for t, s, _, _ in msgs if t == "/a"] == [0, 1, 2, 3, 4]
    frames = [(s, t, d) for topic, s, t, d in msgs if topic == "/can/leg1"]
    assert [s for s, _, _ in frames] == [0, 1, 2, 3, 4]
    assert frames[2][2] == {"bus": "leg1", "id": 0x181, "dlc": 2, "data": "02ab", "dir": "rx",
                            "t_ns": 21}
    assert frames[2][1] == 21


def test_numpy_values_and_nan_encode_as_plain_json():
    msg = {"v": np.array([1.5, np.nan, 3.0]), "i": np.int64(4), "b": np.bool_(True),
           "f": float("inf"), "m": np.zeros((2, 2)), "s": "NaN is a word"}
    out = json.loads(encode_message(msg))
    assert out == {"v": [1.5, None, 3.0], "i": 4, "b": True, "f": None,
                   "m": [[0.0, 0.0], [0.0, 0.0]], "s": "NaN is a word"}
    assert json.loads(encode_message({"x": 0.1 + 0.2}))["x"] == 0.1 + 0.2  # exact round trip


def test_nan_is_written_as_null_which_the_schema_reports(tmp_path):
    schema = object_schema({"p": vector(3, "m"), "q": number("N")})
    body = json.loads(encode_message({"p": np.array([np.nan, 1, 2]), "q": math.nan}))
    assert body == {"p": [None, 1.0, 2.0], "q": None}
    errors = list(jsonschema.Draft202012Validator(schema).iter_errors(body))
    assert len(errors) == 2  # a NaN in a log is a finding: the message check shows it


def test_fast_path_writes_the_same_bytes_as_the_library(tmp_path):
    blobs = []
    for fast in (True, False):
        path = tmp_path / f"{fast}.mcap"
        with Recorder(path, metadata=META, chunk_size=4096) as rec:
            rec._writer.fast = fast and rec._writer.fast
            record_cycles(rec, SyntheticRobot(seed=3), 30)
        blobs.append(path.read_bytes())
    assert blobs[0] == blobs[1]


def test_flush_cadence_puts_everything_before_the_boundary_on_disk(tmp_path):
    path = tmp_path / "live.mcap"
    period = 30_000_000  # 10 cycles of 3 ms
    rec = Recorder(path, metadata=META, flush_period_ns=period)
    robot = SyntheticRobot(seed=1)
    record_cycles(rec, robot, 25)  # cycles 0..24 -> t up to 72 ms; boundaries at 0, 30, 60 ms
    on_disk = []
    for _, op, body in Scanner(path):  # read while the recorder is still open
        if op == Opcode.CHUNK:
            on_disk += [t for _, t, _, _ in iter_chunk_messages(chunk_payload(parse_chunk(body)),
                                                                None)]
    assert on_disk, "nothing flushed"
    assert max(on_disk) < 60_000_000 <= max(on_disk) + 3_000_000  # chunk [30, 60) ms is complete
    per_cycle = 53 + 8 + 2 + 1  # frames, 4 x (estimate, control), imu + executive, truth
    assert len(on_disk) == 20 * per_cycle + 2 + 1  # + /fw/mode at k=0 and 1, /fw/hal at k=0
    rec.close()
    rec.close()  # idempotent


def test_refuses_what_a_log_cannot_hold(tmp_path):
    rec = Recorder(tmp_path / "e.mcap", metadata={})
    cid = rec.channel("/a", object_schema({"x": number("m"), "s": string()}))
    rec.write(cid, 100, {"x": 1.0, "s": "a"})
    with pytest.raises(RecorderError, match="before the previous"):
        rec.write(cid, 99, {"x": 1.0, "s": "a"})
    with pytest.raises(RecorderError, match="unknown channel"):
        rec.write(42, 200, {"x": 1.0})
    with pytest.raises(RecorderError, match="already registered"):
        rec.channel("/a", object_schema({"x": number("m")}))
    with pytest.raises(RecorderError, match="must start with '/'"):
        rec.channel("b", object_schema({"x": number("m")}))
    with pytest.raises(RecorderError, match="nondeterministic field 'y'"):
        rec.channel("/c", object_schema({"x": number("m")}), nondeterministic_fields=["y"])
    with pytest.raises(RecorderError, match="direction"):
        rec.frame("leg0", 5, 0x10, b"", "both")
    with pytest.raises(RecorderError, match="bus name"):
        rec.frame("leg 0", 5, 0x10, b"", "tx")
    with pytest.raises(RecorderError, match="not JSON serializable: object"):
        rec.write(cid, 300, {"x": object(), "s": ""})
    rec.close()
    with pytest.raises(RecorderError, match="closed"):
        rec.write(cid, 400, {"x": 1.0, "s": "a"})


def test_bad_metadata_is_refused_before_any_file_is_created(tmp_path):
    path = tmp_path / "m.mcap"
    with pytest.raises(RecorderError, match="'seed'"):
        Recorder(path, metadata={"seed": 7})  # type: ignore[dict-item]
    assert not path.exists()
    with pytest.raises(LogFileError, match="cannot create log"):
        Recorder(tmp_path / "no" / "dir.mcap", metadata={})


def test_declare_publish_is_the_firmware_telemetry_protocol(tmp_path):
    from firmware.telemetry import Telemetry

    path = tmp_path / "t.mcap"
    schema = object_schema({"tick": integer(), "exec": nested({"a": integer("ns")})})
    with Recorder(path, metadata={}) as rec:
        assert isinstance(rec, Telemetry)
        rec.declare("/fw/x", schema, ("exec",))
        rec.declare("/fw/x", schema, ("exec",))  # identical redeclaration: fine
        rec.publish("/fw/x", 5, {"tick": 1, "exec": {"a": 3}})
        with pytest.raises(RecorderError, match="before it was declared"):
            rec.publish("/fw/y", 5, {})
    with path.open("rb") as fh:
        (msg,) = [json.loads(m.data) for _, _, m in make_reader(fh).iter_messages()]
    assert msg == {"tick": 1, "exec": {"a": 3}}



def test_taps_observers_and_binary_channels(tmp_path):
    import foxglove.messages as fm

    from tools.logtools.reader import open_log

    path = tmp_path / "tap.mcap"
    seen, taps = [], []
    with Recorder(path, metadata=META, sim_epoch_ns=1_000) as rec:
        rec.declare("/a", object_schema({"x": number("m")}))
        rec.observe("/a", lambda t, m: seen.append((t, dict(m))))
        rec.add_tap(lambda cid, t, data: taps.append((rec.channel_meta[cid].topic, t)))
        sc = fm.Log.get_schema()
        cid = rec.binary_channel("/log", sc.name, sc.encoding, sc.data, "protobuf")
        rec.publish("/a", 5, {"x": 1.5})
        rec.write_encoded(cid, 7, fm.Log(message="hello", name="t").encode())
    assert seen == [(5, {"x": 1.5})]
    assert taps == [("/a", 1_005), ("/log", 1_007)]
    with open_log(path) as log:
        got = {ch.topic: (t, m) for ch, t, m in log.decoded(None)}
        assert log.sim_epoch_ns() == 1_000
    assert got["/a"] == (1_005, {"x": 1.5})
    assert got["/log"][1]["message"] == "hello" and got["/log"][0] == 1_007


def _frame_stream(seed: int, cycles: int) -> list[list[tuple[str, int, int, bytes, str]]]:
    """Per cycle, a burst of frames on several buses in time order (what a lockstep tick taps)."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(cycles):
        t0 = k * 3_000_000
        burst = []
        for j in range(int(rng.integers(0, 20))):
            bus = ("leg0", "leg1", "body")[int(rng.integers(0, 3))]
            data = rng.integers(0, 256, int(rng.integers(0, 9)), dtype=np.uint8).tobytes()
            burst.append((bus, t0 + 1000 * j, int(rng.integers(0, 0x800)), data,
                          ("tx", "rx")[int(rng.integers(0, 2))]))
        out.append(burst)
    return out


@pytest.mark.parametrize("fast", [True, False])
def test_frames_batch_writes_the_bytes_of_the_frame_loop(tmp_path, fast):
    # small chunks and a flush period of 4 cycles: chunk closes and cadence flushes fall inside
    # batches; the library path (fast off) must give the same file too
    blobs = []
    for batched in (True, False):
        path = tmp_path / f"{batched}.mcap"
        with Recorder(path, metadata=META, chunk_size=2048, flush_period_ns=12_000_000) as rec:
            rec._writer.fast = fast and rec._writer.fast
            cid = rec.channel("/a", object_schema({"x": number("m")}))
            for k, burst in enumerate(_frame_stream(5, 60)):
                rec.write(cid, k * 3_000_000, {"x": k})
                if batched:
                    rec.frames(burst)
                else:
                    for f in burst:
                        rec.frame(*f)
            n = rec.messages
        blobs.append(path.read_bytes())
        assert n == 60 + sum(len(b) for b in _frame_stream(5, 60))
    assert blobs[0] == blobs[1]


def test_frames_batch_refuses_what_frame_refuses(tmp_path):
    rec = Recorder(tmp_path / "e.mcap", metadata={})
    rec.frame("leg0", 10, 0x10, b"", "tx")
    with pytest.raises(RecorderError, match="direction"):
        rec.frames([("leg0", 20, 0x10, b"", "both")])
    with pytest.raises(RecorderError, match="out of range"):
        rec.frames([("leg0", 20, 0x2000_0000, b"", "tx")])
    with pytest.raises(RecorderError, match="before the previous"):
        rec.frames([("leg0", 30, 0x10, b"", "tx"), ("leg0", 5, 0x10, b"", "tx")])
    rec.close()
    with pytest.raises(RecorderError, match="closed"):
        rec.frames([("leg0", 40, 0x10, b"", "tx")])


def test_append_many_writes_the_bytes_of_the_append_loop_with_times_out_of_order(tmp_path):
    # a tick's frames come bus after bus, each bus's stamps from the tick start: a batch's
    # log times go back and forth, and small chunks close inside the batches
    from tools.fast_mcap_writer import FastWriter

    rng = np.random.default_rng(11)
    batches = [[(int(c), 3_000_000 * k + int(rng.integers(0, 2_000_000)), rng.bytes(40), k)
                for c in rng.integers(1, 4, size=int(rng.integers(1, 40)))] for k in range(60)]
    blobs = []
    for many in (True, False):
        path = tmp_path / f"{many}.mcap"
        with path.open("wb") as fh:
            w = FastWriter(fh, chunk_size=1500)
            assert w.fast
            w.start("", "test")
            sid = w.register_schema("s", "jsonschema", b"{}")
            for c in (1, 2, 3):
                assert w.register_channel(f"/c{c}", "json", sid) == c
            for b in batches:
                if many:
                    w.append_many(b)
                else:
                    for m in b:
                        w.append(*m)
            w.finish()
        blobs.append(path.read_bytes())
    assert blobs[0] == blobs[1]


def _frame_batches(seed: int, cycles: range, buses: tuple[str, ...]):
    """Per cycle, frames in bus runs as the lockstep taps hand them over: (frames, spans), each
    frame (t_ns, id, data); stamps grow along each bus, ids of every size, 0..8 data bytes."""
    rng = np.random.default_rng(seed)
    out = []
    for k in cycles:
        t0 = k * 3_000_000
        frames, spans = [], []
        for _ in range(int(rng.integers(0, 8))):
            bus = buses[int(rng.integers(0, len(buses)))]
            n = int(rng.integers(1, 8))
            for j in range(n):
                fid = int(rng.choice([0, 0x80, 0x181, 0x201, 0x7FF, 0x1FFFFFFF,
                                      int(rng.integers(0, 0x800))]))
                data = rng.integers(0, 256, int(rng.integers(0, 9)), dtype=np.uint8).tobytes()
                frames.append((t0 + 1000 * len(frames) + j, fid, data))
            spans.append((bus, n))
        out.append((frames, spans))
    return out


@pytest.mark.parametrize(("chunk_size", "period_ns"), [(1 << 20, 1_000_000_000),
                                                       (2048, 12_000_000)])
def test_compiled_frame_batches_write_the_bytes_of_the_reference(tmp_path, monkeypatch,
                                                                  chunk_size, period_ns):
    # the kernel's records against `frames` (the reference): every field, chunk closes and
    # cadence flushes inside a tick, a bus appearing late, a bus name too long for the kernel
    from tools import frame_records

    calls = []
    kernel = frame_records.encode_frames
    monkeypatch.setattr(frame_records, "encode_frames",
                        lambda *a: calls.append(1) or kernel(*a))
    long_bus = "b" * 60
    stream = _frame_batches(3, range(80), ("leg0", "leg1", "body"))
    stream += _frame_batches(4, range(80, 120), ("leg0", "leg2", long_bus))
    tx = frozenset({0x80, 0x201})
    blobs = []
    for compiled in (True, False):
        path = tmp_path / f"{compiled}.mcap"
        with Recorder(path, metadata=META, chunk_size=chunk_size, flush_period_ns=period_ns,
                      sim_epoch_ns=1_700_000_000_000_000_000) as rec:
            cid = rec.channel("/a", object_schema({"x": number("m")}))
            for k, (frames, spans) in enumerate(stream):
                t = k * 3_000_000
                rec.write(cid, t, {"x": k})
                rec.frame_batches(frames, spans, tx, compiled=compiled)
            n = rec.messages
        blobs.append(path.read_bytes())
        assert n == len(stream) + sum(len(f) for f, _ in stream)
    assert blobs[0] == blobs[1]
    assert len(calls) > len(stream) // 3  # the kernel did write most ticks


def test_compiled_frame_batches_write_across_chunk_closes_and_flushes(tmp_path, monkeypatch):
    # small chunks and a 12 ms flush period: most ticks close a chunk or reach a flush, with
    # telemetry held before the frames; the kernel writes them all (the reference path only
    # for a tick with a bus it has not seen) and the file is the reference's
    from tools.recorder import Recorder as Rec

    stream = _frame_batches(7, range(150), ("leg0", "leg1", "body"))
    tx = frozenset({0x80, 0x201})
    reference = Rec.frames
    python_ticks = []
    blobs = []
    for compiled in (True, False):
        path = tmp_path / f"{compiled}.mcap"
        with Recorder(path, metadata=META, chunk_size=1500, flush_period_ns=12_000_000) as rec:
            cid = rec.channel("/a", object_schema({"x": number("m")}))
            def counted(self, f, on=compiled):
                if on:
                    python_ticks.append(1)
                reference(self, f)

            monkeypatch.setattr(Rec, "frames", counted)
            seen: set[str] = set()
            new_bus_ticks = []
            for k, (frames, spans) in enumerate(stream):
                rec.write(cid, k * 3_000_000, {"x": k, "pad": "y" * (k % 40)})
                rec.write(cid, k * 3_000_000 + 1, {"x": -k})
                if frames and not {b for b, _ in spans} <= seen:
                    new_bus_ticks.append(k)
                seen |= {b for b, _ in spans}
                rec.frame_batches(frames, spans, tx, compiled=compiled)
            assert rec.flushes > len(stream) // 5
        blobs.append(path.read_bytes())
    assert blobs[0] == blobs[1]
    assert len(python_ticks) == len(new_bus_ticks)  # no tick fell back for a close or a flush


def test_compiled_frame_batches_refuse_what_frame_refuses(tmp_path):
    rec = Recorder(tmp_path / "e.mcap", metadata={})
    rec.frame("leg0", 10, 0x10, b"", "tx")
    with pytest.raises(RecorderError, match="out of range"):
        rec.frame_batches([(20, 0x2000_0000, b"")], [("leg0", 1)], {0x10})
    with pytest.raises(RecorderError, match="before the previous"):
        rec.frame_batches([(30, 0x10, b""), (5, 0x10, b"")], [("leg0", 2)], {0x10})
    assert rec.messages == 2  # the kernel wrote nothing of a refused tick; the reference one
    rec.close()


def test_chunks_are_compressed_at_the_writers_zstd_level(tmp_path):
    import mcap.writer
    import zstandard
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    from tools.fast_mcap_writer import ZSTD_LEVEL

    path = tmp_path / "z.mcap"
    _record(path, cycles=40, chunk_size=4096)
    with path.open("rb") as fh:
        chunks = [r for r in StreamReader(fh, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(chunks) > 2 and all(c.compression == "zstd" for c in chunks)
    level = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
    for c in chunks:
        raw = zstandard.ZstdDecompressor().decompress(c.data, max_output_size=c.uncompressed_size)
        assert level.compress(raw) == c.data
    assert mcap.writer.zstandard is zstandard  # the library's own module is back after each


def test_background_chunk_compression_writes_the_bytes_of_the_calling_thread(tmp_path):
    # chunks closed by size compress in a worker and reach the file at the next chunk close,
    # flush or finish: the same file as compressing each at once, and a flush leaves nothing out
    from tools import fast_mcap_writer

    blobs = []
    for background in (True, False):
        path = tmp_path / f"{background}.mcap"
        with path.open("wb") as fh:
            w = fast_mcap_writer.FastWriter(fh, chunk_size=700, background=background)
            assert w.background is background
            w.start("", "test")
            sid = w.register_schema("s", "jsonschema", b"{}")
            cid = w.register_channel("/a", "json", sid)
            for k in range(300):
                w.append(cid, k, b'{"k":%d,"pad":"%s"}' % (k, b"x" * (k % 50)), k)
                if k % 97 == 96:
                    w.flush()
                    on_disk = path.stat().st_size
                    assert on_disk == fh.tell()  # every chunk closed so far is in the file
                if k == 150:
                    w.add_metadata("late", {"k": "150"})
            w.finish()
        blobs.append(path.read_bytes())
    assert blobs[0] == blobs[1]
    with (tmp_path / "True.mcap").open("rb") as fh:
        assert sum(1 for _ in make_reader(fh).iter_messages()) == 300


def test_background_compression_is_a_recorder_option(tmp_path):
    for on in (True, False):
        with Recorder(tmp_path / f"{on}.mcap", metadata={}, background_compression=on) as rec:
            assert rec._writer.background is on
