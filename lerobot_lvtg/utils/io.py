"""Atomic writers: a reader (or a crash) sees the old file or folder or the new one, never a partial one.

Each file writer puts the bytes in a temporary file in the destination folder, fsyncs it, and renames it
over the destination (`os.replace`, atomic on POSIX within one file system). On any error, including one
while serialising, the destination is left as it was and the temporary file is removed. Whole folders
(datasets, demo runs) are built in a `StagedDir` and renamed into place the same way.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from lerobot_lvtg.utils.errors import NotWritableError
from lerobot_lvtg.utils.paths import replace_dir

# `mkstemp` creates 0600 files; give written files the usual mode (0666 minus the umask) instead. Reading the
# umask means setting it, so this is done once at import, not per write (that would race with other threads).
_UMASK = os.umask(0o022)
os.umask(_UMASK)
_FILE_MODE = 0o666 & ~_UMASK

# One value of an innermost list as `json.dumps(indent=...)` writes it here: a number or null.
_SCALAR = r"(?:-?[0-9.eE+-]+|null)"
# An innermost list of numbers spread over lines by `indent`. Items are separated by a comma and a *literal*
# newline, which never occurs inside a JSON string (it is escaped there), so text in strings is never matched.
_NUMBER_LIST = re.compile(rf"\[\n\s*({_SCALAR}(?:,\n\s*{_SCALAR})*)\n\s*\]")


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Write `data` to `path` atomically, creating the parent folders.

    Raises:
        NotWritableError: The folder cannot be created or written to (the message names it).
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except (PermissionError, FileExistsError, NotADirectoryError) as e:
        # Name the folder the user gave, not the hidden temporary file.
        raise NotWritableError(
            f"cannot write {path}: folder {path.parent} is not writable ({e.strerror})"
        ) from None
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), _FILE_MODE)
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write `text` to `path` atomically as UTF-8."""
    if not isinstance(text, str):
        raise TypeError(f"text for {path} must be a str, got {type(text).__name__}")
    write_bytes_atomic(path, text.encode("utf-8"))


def _finite_or_none(value: Any) -> Any:
    """Copy of `value` with NaN / inf floats (at any depth of dicts, lists, tuples) replaced by None."""
    if isinstance(value, float):  # also numpy.float64, a float subclass
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_none(v) for v in value]
    return value


def write_json_atomic(path: str | Path, content: Any, default: Callable[[Any], Any] | None = None) -> None:
    """Write `content` as indented JSON atomically, with innermost lists of numbers on one line.

    The output is `json.dumps(content, indent=2)` plus a trailing newline, except that each innermost list of
    numbers is written on one line (so matrices read row by row). Non-finite floats (NaN, inf, -inf), which
    `json.dumps` would write as the invalid tokens `NaN` / `Infinity`, are written as `null`, so the file is
    valid JSON for any reader; this also applies to values returned by `default`. A reader gets `None` back
    for them, not `nan`.

    Args:
        path: Destination file; parent folders are created.
        content: JSON-serialisable value (dicts, lists, tuples, str, numbers, bool, None).
        default: `json.dumps`'s converter for values JSON does not know (e.g. `str` for paths, `float` for
            numpy float32); its result is serialised in turn. Without it such a value raises `TypeError`.

    Raises:
        TypeError: A value is not serialisable (and `default` does not convert it). The file is untouched.
    """
    converter = None if default is None else (lambda obj: _finite_or_none(default(obj)))
    # allow_nan=False: anything non-finite that got past the conversion is an error, never invalid JSON.
    text = json.dumps(_finite_or_none(content), indent=2, default=converter, allow_nan=False)
    text = _NUMBER_LIST.sub(lambda m: "[" + ", ".join(v.strip() for v in m.group(1).split(",")) + "]", text)
    write_text_atomic(path, text + "\n")


def write_png_atomic(path: str | Path, image_rgb: np.ndarray) -> None:
    """Write an RGB uint8 image (H, W, 3) as a lossless PNG, atomically."""
    ok, buf = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(image_rgb), cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(f"could not encode PNG for {path}")
    write_bytes_atomic(path, buf.tobytes())


class StagedDir:
    """A hidden sibling of `dest`, `.<name>.tmp-<pid>`, in which a folder is built and then renamed to `dest`.

    Use as a context manager: `commit()` renames the staged folder (or a folder inside it) to `dest`;
    leaving the block, with or without an exception, removes whatever is left of the staging folder. A
    killed run leaves only the staging folder, which `remove_stale_temp_dirs(dest.parent, f".{name}.tmp")`
    removes once its process is gone.

    Args:
        dest: The folder to produce.
        replace: `commit()` replaces an existing `dest` (`replace_dir`: the old folder stays in place until
            the new one is complete); otherwise an existing `dest` is refused.
        create: Create the (empty) staging folder; False leaves it to the caller (e.g. `shutil.copytree`,
            or LeRobot's `LeRobotDataset.create`, which both refuse an existing folder).
    """

    def __init__(self, dest: str | Path, *, replace: bool = False, create: bool = True):
        self.dest = Path(dest)
        self.replace = replace
        self.path = self.dest.with_name(f".{self.dest.name}.tmp-{os.getpid()}")
        self.committed = False
        try:
            self.dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.rmtree(self.path, ignore_errors=True)
            if create:
                self.path.mkdir()
        except (PermissionError, NotADirectoryError) as e:
            raise NotWritableError(
                f"cannot write {self.dest}: folder {self.dest.parent} is not writable ({e.strerror})"
            ) from None

    def __enter__(self) -> StagedDir:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.abort()

    def commit(self, built: str | Path | None = None) -> Path:
        """Rename `built` (default: the staging folder itself) to `dest`; returns `dest`.

        Raises:
            FileExistsError: `dest` exists and `replace` is false.
        """
        built = Path(built) if built is not None else self.path
        if self.replace:
            replace_dir(built, self.dest)
        elif self.dest.exists():
            raise FileExistsError(f"{self.dest} appeared while it was being written; not overwriting it")
        else:
            os.rename(built, self.dest)
        self.committed = True
        return self.dest

    def abort(self) -> None:
        """Remove the staging folder (what is left of it after a commit of a folder inside it)."""
        shutil.rmtree(self.path, ignore_errors=True)
