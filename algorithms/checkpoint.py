"""Atomic checkpoint files.

A checkpoint is one ``torch.save`` file, written to a temporary file in the target directory,
flushed and fsynced, then renamed over the destination with ``os.replace`` (atomic on POSIX): a
reader, or a run killed mid-write, sees the previous complete file or the new complete file, never a
torn one. Files load with ``torch.load(weights_only=True)``: numpy arrays (replay buffer, env state,
statistics) are stored as tensors tagged with their dtype and restored as numpy arrays.

In a checkpoint directory the learners write ``checkpoint_<episodes>.pt`` (zero-padded, so names
sort by episode) and keep the newest ``keep`` of them.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch

_NDARRAY = "__ndarray__"
_PATTERN = re.compile(r"^checkpoint_(\d+)\.pt$")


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
    """``torch.save(obj)`` to ``path`` via a temporary file in the same directory and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            torch.save(obj, f)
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


def load(path: str | os.PathLike) -> dict:
    return torch.load(Path(path), map_location="cpu", weights_only=True)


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


def prune(directory: str | os.PathLike, keep: int) -> None:
    """Delete all but the newest ``keep`` checkpoints."""
    for old in list_checkpoints(directory)[:-keep]:
        old.unlink(missing_ok=True)
