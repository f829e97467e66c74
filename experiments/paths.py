"""Output folders: create, refuse to clobber, check writability, all as one-line user errors."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from experiments.errors import UserError

MARKER = ".rostrack"  # written into every folder rostrack creates; --overwrite only removes those


def prepare_output_dir(
    path: str | Path, overwrite: bool = False, resume: bool = False, what: str = "output folder", can_resume: bool = False
) -> Path:
    """Create ``path`` for a new result.

    An existing non-empty folder is refused unless ``resume`` (kept as is) or ``overwrite``
    (removed first, but only if rostrack made it: it holds the ``.rostrack`` marker).
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UserError(f"{what} {path} exists and is not a folder")
    if path.is_dir() and any(path.iterdir()):
        if resume:
            ensure_writable(path, what)
            return path
        if not overwrite:
            hint = "pass --overwrite to replace it or --resume to continue it" if can_resume else "pass --overwrite to replace it"
            raise UserError(f"{what} {path} already exists; {hint}")
        if not (path / MARKER).exists():
            raise UserError(f"{what} {path} was not made by rostrack (no {MARKER} marker); refusing to delete it")
        try:
            shutil.rmtree(path)
        except OSError as exc:
            raise UserError(f"cannot remove {what} {path}: {exc.strerror or exc}") from None
    elif resume and not path.exists():
        raise UserError(f"{what} {path} does not exist; nothing to resume (drop --resume to start a new run)")
    make_dir(path, what)
    (path / MARKER).write_text("made by rostrack; `--overwrite` may delete this folder\n", encoding="utf-8")
    return path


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
