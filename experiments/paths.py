"""Output folders: create, refuse to clobber, check writability, lock, all as one-line user errors."""

from __future__ import annotations

import fcntl
import os
import shutil
from pathlib import Path

from experiments.errors import UserError

MARKER = ".rostrack"  # written into every folder rostrack creates; --overwrite only removes those
LOCK = ".lock"  # a training process holds an flock on <run folder>/.lock; the file holds its PID


def prepare_output_dir(
    path: str | Path, overwrite: bool = False, resume: bool = False, what: str = "output folder", can_resume: bool = False
) -> Path:
    """Create ``path`` for a new result.

    An existing non-empty folder is refused unless ``resume`` (kept as is) or ``overwrite``
    (removed first, but only if rostrack made it: it holds the ``.rostrack`` marker).
    """
    path = Path(path)
    action = _check_output_dir(path, overwrite, resume, what, can_resume)
    if action == "keep":
        return path
    if action == "clear":
        _clear(path, what)
    make_dir(path, what)
    _mark(path)
    return path


def claim_run_dir(path: str | Path, overwrite: bool = False, resume: bool = False) -> FolderLock:
    """The lock of the training run folder ``path``, which the caller holds until it ends
    (``FolderLock.release``): a second process on the folder, to resume it or to ``--overwrite``
    it, is refused naming the holder's PID. The refusals of ``prepare_output_dir`` come first; an
    existing folder gets only its lock file, a new one is created empty."""
    path, what = Path(path), "run folder"
    _check_output_dir(path, overwrite, resume, what, can_resume=True)
    make_dir(path, what)
    return FolderLock(path, what)


def prepare_run_dir(path: str | Path, overwrite: bool = False, resume: bool = False) -> Path:
    """``prepare_output_dir`` for a training run whose folder this process has claimed
    (``claim_run_dir``); ``--overwrite`` empties it but keeps its lock file, so no third process
    can lock it in between."""
    path, what = Path(path), "run folder"
    action = _check_output_dir(path, overwrite, resume, what, can_resume=True)  # again: it may have changed before the lock
    if action == "clear":
        _clear(path, what, keep=LOCK)
    if action != "keep":
        _mark(path)
    return path


class FolderLock:
    """An exclusive ``fcntl.flock`` on ``<folder>/.lock``, which then holds this process's PID.
    ``release`` (or the end of the process, even by SIGKILL) frees it; the file stays."""

    def __init__(self, folder: Path, what: str = "folder"):
        self.path = Path(folder) / LOCK
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise UserError(f"cannot create the lock file {self.path}: {exc.strerror or exc}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "unknown"
            os.close(fd)
            raise UserError(
                f"{what} {folder} is in use by process {holder} (it holds {self.path}); wait for it to end or stop it"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd: int | None = fd

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def _check_output_dir(path: Path, overwrite: bool, resume: bool, what: str, can_resume: bool) -> str:
    """The refusals of ``prepare_output_dir``, before anything is changed: "keep" (resume an
    existing folder), "clear" (remove an existing folder first) or "create"."""
    if path.exists() and not path.is_dir():
        raise UserError(f"{what} {path} exists and is not a folder")
    if path.is_dir() and any(p.name != LOCK for p in path.iterdir()):
        if resume:
            ensure_writable(path, what)
            return "keep"
        if not overwrite:
            hint = "pass --overwrite to replace it or --resume to continue it" if can_resume else "pass --overwrite to replace it"
            raise UserError(f"{what} {path} already exists; {hint}")
        if not (path / MARKER).exists():
            raise UserError(f"{what} {path} was not made by rostrack (no {MARKER} marker); refusing to delete it")
        return "clear"
    if resume and not path.exists():
        raise UserError(f"{what} {path} does not exist; nothing to resume (drop --resume to start a new run)")
    return "create"


def _clear(path: Path, what: str, keep: str | None = None) -> None:
    """Remove folder ``path`` (all of it, or all but its entry ``keep``)."""
    try:
        if keep is None:
            shutil.rmtree(path)
            return
        for entry in path.iterdir():
            if entry.name == keep:
                continue
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()
    except OSError as exc:
        raise UserError(f"cannot remove {what} {path}: {exc.strerror or exc}") from None


def _mark(path: Path) -> None:
    (path / MARKER).write_text("made by rostrack; `--overwrite` may delete this folder\n", encoding="utf-8")


def make_dir(path: str | Path, what: str = "output folder") -> Path:
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except PermissionError:
        raise UserError(f"cannot create {what} {path}: permission denied") from None
    except FileExistsError:
        raise UserError(f"cannot create {what} {path}: a file is in the way") from None
    except OSError as exc:
        raise UserError(f"cannot create {what} {path}: {exc.strerror or exc}") from None
    ensure_writable(path, what)
    return path


def ensure_writable(path: Path, what: str = "output folder") -> None:
    if not os.access(path, os.W_OK | os.X_OK):
        raise UserError(f"{what} {path} is not writable")
    probe = path / ".rostrack-write-test"
    try:
        probe.write_text("", encoding="utf-8")
        probe.unlink()
    except OSError as exc:
        raise UserError(f"{what} {path} is not writable: {exc.strerror or exc}") from None


def ensure_parent_writable(file: str | Path, what: str = "output file") -> Path:
    """Create the parent folder of ``file`` and check it can be written."""
    file = Path(file)
    if file.is_dir():
        raise UserError(f"{what} {file} is a folder; expected a file path")
    make_dir(file.parent if str(file.parent) else Path("."), what=f"folder of the {what}")
    return file
