"""Atomic file output, the one way every DexFruit writer replaces a file."""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO


@contextmanager
def atomic_output(path: Path) -> Iterator[BinaryIO]:
    """A binary file that replaces `path` only once the block finishes without error.

    A crash or a full disk mid-write leaves the previous file (or none), never a
    truncated one that a later stage would take for a result.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # Same folder (os.replace must not cross filesystems); opened with "x", not mkstemp, so
    # the file gets the umask's permissions instead of mkstemp's owner-only 0600.
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        with open(tmp, "xb") as f:
            yield f
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
