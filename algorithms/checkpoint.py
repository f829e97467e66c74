"""Checkpoint files: atomic, self-verifying.

File format 2 (``FILE_FORMAT``): one ASCII header line, then the bytes of one ``torch.save``::

    ROSTRACK-CHECKPOINT 2 sha256=<64 hex digits> bytes=<payload length>\\n
    <payload: torch.save bytes>

``load`` reads the header, checks the payload's length and SHA-256 digest, then
``torch.load(weights_only=True)``-s it, so a flipped bit, a truncated or an empty file is a
``CorruptCheckpointError`` naming the file, never a silently changed policy or a torch traceback. A
file without the header is format 1 (rostrack before the digest: a bare ``torch.save`` file) and
loads as before, unverified. What the payload of a learner holds is documented in
``algorithms.state`` (its ``format`` key is the learner-state format, also 2).

Writes go to a temporary file in the target directory, flushed and fsynced, then renamed over the
destination with ``os.replace`` (atomic on POSIX): a reader, or a run killed mid-write, sees the
previous complete file or the new complete file, never a torn one. Numpy arrays (replay buffer, env
state, statistics) are stored as tensors tagged with their dtype and restored as numpy arrays.

In a checkpoint directory the learners write ``checkpoint_<episodes>.pt`` (zero-padded, so names
sort by episode) and keep the newest ``keep`` of them. A process killed mid-write leaves its
temporary ``.<name>.tmp-<pid>``; ``remove_stale_temporaries`` deletes those of dead processes.
"""

from __future__ import annotations

import hashlib
import io
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch

FILE_FORMAT = 2
MAGIC = b"ROSTRACK-CHECKPOINT "
_ZIP = b"PK\x03\x04"  # how a format-1 file (torch.save's zip) begins
_HEADER = re.compile(rb"ROSTRACK-CHECKPOINT (\d+) sha256=([0-9a-f]{64}) bytes=(\d+)")
_NDARRAY = "__ndarray__"
_PATTERN = re.compile(r"^checkpoint_(\d+)\.pt$")
_TEMPORARY = re.compile(r"^\..+\.tmp-(\d+)$")  # atomic_save's .<name>.tmp-<pid>


class CorruptCheckpointError(ValueError):
    """Checkpoint file ``path`` cannot be used: ``reason`` says why (one line)."""

    def __init__(self, path: str | os.PathLike, reason: str):
        self.path, self.reason = Path(path), reason
        super().__init__(f"checkpoint {path} is corrupt: {reason}")


def to_saveable(tree: Any) -> Any:
    """Nested dicts/lists/tuples with numpy arrays and scalars -> the same with tensors (weights_only-safe)."""
    if isinstance(tree, np.ndarray):
        return {_NDARRAY: torch.from_numpy(np.ascontiguousarray(tree)).clone()}
    if isinstance(tree, np.generic):
        return tree.item()
    if isinstance(tree, dict):
        return {k: to_saveable(v) for k, v in tree.items()}
    if isinstance(tree, (list, tuple)):
        return type(tree)(to_saveable(v) for v in tree)
    return tree


def from_saveable(tree: Any) -> Any:
    """Inverse of ``to_saveable``."""
    if isinstance(tree, dict):
        if set(tree) == {_NDARRAY}:
            return tree[_NDARRAY].numpy()
        return {k: from_saveable(v) for k, v in tree.items()}
    if isinstance(tree, (list, tuple)):
        return type(tree)(from_saveable(v) for v in tree)
    return tree


def atomic_save(obj: Any, path: str | os.PathLike) -> Path:
    """``torch.save(obj)`` behind a format-2 header to ``path``, via a temporary file in the same
    directory and ``os.replace``."""
    path = Path(path)
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    payload = buffer.getbuffer()
    digest = hashlib.sha256(payload).hexdigest()
    header = f"{MAGIC.decode()}{FILE_FORMAT} sha256={digest} bytes={len(payload)}\n".encode()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            f.write(header)
            f.write(payload)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
    return path


def load(path: str | os.PathLike) -> Any:
    """The object saved in ``path``: its digest verified (format 2), or as is (format 1, no header).
    A damaged, truncated, empty or foreign file is a ``CorruptCheckpointError``."""
    path = Path(path)
    data = path.read_bytes()
    if not data:
        raise CorruptCheckpointError(path, "the file is empty")
    if data.startswith(MAGIC):
        header, _, payload = data.partition(b"\n")
        match = _HEADER.fullmatch(header)
        if match is None:
            raise CorruptCheckpointError(path, "its ROSTRACK-CHECKPOINT header line is damaged")
        version, digest, size = int(match.group(1)), match.group(2).decode(), int(match.group(3))
        if version != FILE_FORMAT:
            reason = f"its header names file format {version}; this code reads 1 and {FILE_FORMAT} (written by a newer rostrack, or damaged)"
            raise CorruptCheckpointError(path, reason)
        if len(payload) != size:
            reason = f"its payload has {len(payload)} bytes, the header says {size} (truncated or damaged)"
            raise CorruptCheckpointError(path, reason)
        if hashlib.sha256(payload).hexdigest() != digest:
            reason = "its SHA-256 digest does not match the header (the file changed after it was written)"
            raise CorruptCheckpointError(path, reason)
        what = "its payload does not load although its digest is valid"
    elif data.startswith(_ZIP):
        payload = data
        what = "a format-1 file (no header) that is not a complete torch file (truncated or damaged)"
    else:
        raise CorruptCheckpointError(path, "not a rostrack checkpoint (neither a ROSTRACK-CHECKPOINT header nor a torch file)")
    try:
        return torch.load(io.BytesIO(payload), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises RuntimeError, EOFError, UnpicklingError, ... for bad bytes
        raise CorruptCheckpointError(path, f"{what} ({type(exc).__name__})") from None


def checkpoint_path(directory: str | os.PathLike, episodes: int) -> Path:
    return Path(directory) / f"checkpoint_{episodes:012d}.pt"


def list_checkpoints(directory: str | os.PathLike) -> list[Path]:
    """Checkpoint files in ``directory``, oldest first (temporary files are ignored)."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in directory.iterdir() if (m := _PATTERN.match(p.name))]
    return [p for _, p in sorted(found)]


def latest_checkpoint(directory: str | os.PathLike) -> Path | None:
    found = list_checkpoints(directory)
    return found[-1] if found else None


def checkpoint_episodes(path: str | os.PathLike) -> int:
    """The episode count in a ``checkpoint_<episodes>.pt`` name."""
    match = _PATTERN.match(Path(path).name)
    if match is None:
        raise ValueError(f"{path} is not named checkpoint_<episodes>.pt")
    return int(match.group(1))


def resolve(path: str | os.PathLike) -> Path:
    """``path`` itself if it is a file, the newest checkpoint in it if it is a directory."""
    path = Path(path)
    if not path.is_dir():
        return path
    latest = latest_checkpoint(path)
    if latest is None:
        raise FileNotFoundError(f"no checkpoint_*.pt in {path}")
    return latest


def remove_stale_temporaries(directory: str | os.PathLike) -> list[Path]:
    """Delete the temporary files of ``atomic_save`` in ``directory`` whose writer is no longer a
    live process (it was killed mid-write); returns them. A live writer's are left alone."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    removed = []
    for path in sorted(directory.iterdir()):
        match = _TEMPORARY.match(path.name)
        if match and path.is_file() and not _is_alive(int(match.group(1))):
            path.unlink(missing_ok=True)
            removed.append(path)
    return removed


def _is_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def prune(directory: str | os.PathLike, keep: int) -> None:
    """Delete all but the newest ``keep`` checkpoints."""
    for old in list_checkpoints(directory)[:-keep]:
        old.unlink(missing_ok=True)
