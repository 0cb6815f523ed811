"""plant-serve's status file: the latest snapshot as JSON, written atomically by its own thread."""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path
from typing import Any

from hal.errors import BusError


class StatusFile:
    """Writes the latest status snapshot to `path` as JSON, atomically, from its own thread.

    Why a thread: replacing a file can block in the kernel for tens of milliseconds (ext4 flushes
    the new file's data before a rename over an existing one commits; seen 18 ms on an idle
    machine, more on a busy disk), and the real-time loop must not stall that long. The thread
    spends its time in system calls, which release the GIL. `submit` only hands over a dict; a
    write error is raised by the next `submit` (or `close`) in the caller's thread.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._cv = threading.Condition()
        self._latest: dict[str, Any] | None = None
        self._closing = False
        self._error: BusError | None = None
        self._thread = threading.Thread(target=self._run, name="status-file", daemon=True)
        self._thread.start()

    def submit(self, status: dict[str, Any]) -> None:
        """Queue `status` (replacing an unwritten older one); raise an earlier write's error."""
        self._raise()
        with self._cv:
            self._latest = status
            self._cv.notify()

    def close(self, final: dict[str, Any] | None = None) -> None:
        """Write `final` (if given) and everything pending, stop the thread, raise an error."""
        with self._cv:
            if final is not None:
                self._latest = final
            self._closing = True
            self._cv.notify()
        self._thread.join()
        self._raise()

    def _raise(self) -> None:
        if self._error is not None:
            e, self._error = self._error, None
            raise e

    def _run(self) -> None:
        while True:
            with self._cv:
                while self._latest is None and not self._closing:
                    self._cv.wait()
                status, self._latest = self._latest, None
                closing = self._closing
            if status is not None:
                try:
                    write_json_atomically(self.path, status)
                except BusError as e:
                    self._error = e
            if closing and self._latest is None:
                return


def write_json_atomically(path: Path, obj: dict[str, Any]) -> None:
    """Write `obj` as JSON to `path` through a temporary file and a rename (never half a file)."""
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")  # two servers never share one
    try:
        tmp.write_text(json.dumps(obj))
        os.replace(tmp, path)
    except OSError as e:
        raise BusError(f"status file {path}: {e.strerror}") from e
