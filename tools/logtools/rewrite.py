"""Write a new log from parts of others (filter, merge, decode): all or nothing.

The output goes to ``OUT.partial`` and is renamed to OUT only when complete, so a failure leaves
nothing half-written; an existing OUT (or an input) is never overwritten. Channels are keyed by
(topic, encodings, schema): the same channel in two inputs becomes one.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from tools.errors import UsageError
from tools.logtools.reader import LogReader


class LogWriter:
    """One output log; use as a context manager (commits on success, removes on error)."""

    def __init__(self, out: str | Path, inputs: list[Path] = ()) -> None:
        self.out = Path(out)
        if self.out.exists():
            raise UsageError(f"-o {self.out}: exists (not overwritten)")
        if any(self.out.resolve() == Path(p).resolve() for p in inputs):
            raise UsageError(f"-o {self.out}: is an input")
        self._tmp = self.out.with_name(self.out.name + ".partial")
        try:
            self._fh = open(self._tmp, "wb")  # noqa: SIM115 (closed in __exit__)
        except OSError as e:
            raise UsageError(f"-o {self.out}: cannot write: {e.strerror}") from None
        self._w = Writer(self._fh, compression=CompressionType.ZSTD)
        self._w.start(profile="", library="wheelleg log")
        self._schemas: dict[tuple[str, str, bytes], int] = {}
        self._channels: dict[tuple, int] = {}
        self._seq: dict[int, int] = {}
        self.messages = 0

    def channel(
        self, topic: str, message_encoding: str, schema_name: str, schema_encoding: str,
        schema_data: bytes, metadata: dict[str, str] | None = None,
    ) -> int:
        skey = (schema_name, schema_encoding, bytes(schema_data))
        sid = self._schemas.get(skey)
        if sid is None:
            sid = self._schemas[skey] = self._w.register_schema(*skey)
        ckey = (topic, message_encoding, sid)
        cid = self._channels.get(ckey)
        if cid is None:
            if any(k[0] == topic for k in self._channels):
                raise UsageError(f"topic {topic}: two inputs give it different schemas")
            cid = self._w.register_channel(topic, message_encoding, sid, dict(metadata or {}))
            self._channels[ckey] = cid
            self._seq[cid] = 0
        return cid

    def channel_of(self, log: LogReader, cid: int) -> int:
        """The output channel for channel `cid` of an input log."""
        if log.summary is None:
            raise UsageError(f"{log.path}: no summary; `wheelleg log recover` it first")
        ch = log.summary.channels[cid]
        sc = log.summary.schemas.get(ch.schema_id)
        return self.channel(
            ch.topic, ch.message_encoding, sc.name if sc else "", sc.encoding if sc else "",
            sc.data if sc else b"", dict(ch.metadata),
        )

    def message(self, cid: int, log_time: int, data: bytes) -> None:
        seq = self._seq[cid]
        self._seq[cid] = seq + 1
        self._w.add_message(cid, log_time, data, log_time, seq)
        self.messages += 1

    def copy_extras(self, log: LogReader, attachments: bool = True) -> None:
        """The input's metadata records (and attachments)."""
        for name, rec in log.metadata().items():
            self._w.add_metadata(name, rec)
        if attachments:
            for a in log.attachments():
                self._w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)

    def add_metadata(self, name: str, record: dict[str, str]) -> None:
        self._w.add_metadata(name, record)

    def add_attachment(self, name: str, media_type: str, data: bytes) -> None:
        self._w.add_attachment(0, 0, name, media_type, data)

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, exc_type: Any, *exc: object) -> None:
        try:
            if exc_type is None:
                self._w.finish()
        finally:
            self._fh.close()
        if exc_type is None:
            os.replace(self._tmp, self.out)
        else:
            self._tmp.unlink(missing_ok=True)
