"""An output file that appears under its name only when complete: nothing half-written."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

from hal.errors import WheellegError
from tools.errors import LogFileError

PART_SUFFIX = ".part"


@contextmanager
def atomic_output(
    path: str | Path, mode: str = "wb", error: type[WheellegError] = LogFileError
) -> Iterator[IO[Any]]:
    """Write to ``PATH.part``, renamed over `path` when the block ends without an error and
    removed when it raises. An `OSError` of the write becomes one `error` line naming `path`;
    the project's own errors pass unchanged (a corrupt input keeps its message)."""
    out = Path(path)
    tmp = out.with_name(out.name + PART_SUFFIX)
    try:
        with tmp.open(mode) as fh:
            yield fh
        os.replace(tmp, out)
    except WheellegError:
        raise
    except OSError as e:
        raise error(f"{out}: cannot write: {e.strerror}") from e
    finally:
        tmp.unlink(missing_ok=True)
