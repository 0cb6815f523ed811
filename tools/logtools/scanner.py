"""A sequential walk over an MCAP file's records that never trusts the file's end.

What `doctor` and `recover` use on a killed run: the records come in file order, and the walk stops
cleanly at the first incomplete one, saying where and why.
"""

from __future__ import annotations

import io
from collections.abc import Iterable, Iterator
from pathlib import Path

from mcap.opcode import Opcode

from tools.logtools.mcap_records import MAGIC, RECORD_HEAD, check_file, opname


class Scanner:
    """Walk a file's records from the start. Iterate for ``(offset, opcode, body)``; bodies of
    opcodes not in `keep` are skipped (returned as ``b""``). Iteration stops cleanly at the first
    incomplete record; then `stop` says where and why (None: reached the footer and the closing
    magic) and `valid_bytes` how much of the file was whole.
    """

    def __init__(self, path: str | Path, *, keep: Iterable[int] | None = None) -> None:
        self.path, self.size = check_file(path)
        self._keep = None if keep is None else set(keep)
        self.stop: str | None = None
        self.valid_bytes = len(MAGIC)

    def __iter__(self) -> Iterator[tuple[int, int, bytes]]:
        size, head_len = self.size, RECORD_HEAD.size
        with self.path.open("rb") as fh:
            fh.seek(len(MAGIC))
            pos = len(MAGIC)
            while True:
                head = fh.read(head_len)
                if len(head) < head_len:
                    self.stop = (
                        f"file ends at byte {size} without a footer"
                        if not head
                        else f"incomplete record header at byte {pos}"
                    )
                    return
                op, length = RECORD_HEAD.unpack(head)
                if pos + head_len + length > size:
                    self.stop = (
                        f"incomplete {opname(op)} record at byte {pos} "
                        f"({size - pos - head_len} of {length} bytes present)"
                    )
                    return
                if self._keep is None or op in self._keep or op == Opcode.FOOTER:
                    body = fh.read(length)
                else:
                    fh.seek(length, io.SEEK_CUR)
                    body = b""
                yield pos, op, body
                pos += head_len + length
                self.valid_bytes = pos
                if op == Opcode.FOOTER:
                    self._closing_magic(fh, pos - head_len - length)
                    return

    def _closing_magic(self, fh: io.BufferedReader, footer_at: int) -> None:
        if fh.read(len(MAGIC)) != MAGIC:
            self.stop = f"the footer at byte {footer_at} lacks the closing magic"
        else:
            self.valid_bytes += len(MAGIC)
