"""Atomic file and folder output, the one way every DexFruit writer replaces one."""

from __future__ import annotations

import json
import os
import shutil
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


def replace_folder(staging: Path, out: Path) -> None:
    """Move a complete ``staging`` folder to ``out``, replacing the folder there.

    The earlier folder is renamed aside before the new one moves in and deleted only after,
    so ``out`` is never a half-written or half-deleted folder.
    """
    staging, out = Path(staging), Path(out)
    replaced = out.with_name(f".{out.name}.replaced-{os.getpid()}")
    if out.exists():
        os.replace(out, replaced)
    os.replace(staging, out)
    shutil.rmtree(replaced, ignore_errors=True)


def claim_folder(out: Path, name: str, record: dict, what: str) -> None:
    """Save ``record`` as ``out/name`` in a new or empty folder; a folder holding one must
    hold the same, so a resumed run never mixes two settings' results."""
    out = Path(out)
    saved = out / name
    wanted = json.loads(json.dumps(record))  # tuples as lists, as read back
    if saved.exists():
        found = json.loads(saved.read_text())
        if found != wanted:
            differ = sorted(k for k in wanted if found.get(k) != wanted[k])
            raise ValueError(
                f"{out} holds another {what}: its {saved.stem} differs in {differ}; choose a "
                "new --out, or repeat the original command to resume it (nothing was changed)"
            )
        return
    if out.exists() and any(out.iterdir()):
        raise ValueError(f"{out} is not empty and holds no {what}; choose a new --out")
    out.mkdir(parents=True, exist_ok=True)
    with atomic_output(saved) as f:
        f.write(json.dumps(wanted, indent=2).encode())
