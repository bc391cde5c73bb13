"""Checks of the files and folders a user names, raising `UsageError`s that name them, and a folder swap.

Each check runs before a command does any work, so a wrong path costs nothing and leaves nothing behind
(LeRobot, given a dataset root that does not exist, creates it and then tries the Hub; `from_pretrained`,
given a local folder that does not exist, reports a malformed Hub repo id).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from lerobot_lvtg.utils.errors import InputNotFoundError, NotWritableError, UsageError

DATASET_INFO = Path("meta") / "info.json"


def is_lerobot_dataset(root: str | Path) -> bool:
    """Whether `root` is a LeRobot dataset folder (it holds `meta/info.json`)."""
    return (Path(root) / DATASET_INFO).is_file()


def _offline() -> bool:
    from huggingface_hub import constants

    return bool(constants.HF_HUB_OFFLINE)


def require_dataset_root(root: str | Path | None, repo_id: str, what: str = "dataset.root") -> Path | None:
    """Check the dataset a command will read; returns `root` as a Path (None stays None).

    A given `root` must be an existing LeRobot dataset folder. Without one, the dataset is LeRobot's cache
    folder for `repo_id`, which must exist when the Hub is off (`HF_HUB_OFFLINE=1`).

    Raises:
        InputNotFoundError: The folder does not exist.
        UsageError: The folder is not a LeRobot dataset, or `repo_id` is empty.
    """
    if root is None:
        if not repo_id:
            raise UsageError(f"`{what.rsplit('.', 1)[0]}.repo_id` is required")
        from lerobot.utils.constants import HF_LEROBOT_HOME

        cached = HF_LEROBOT_HOME / repo_id
        if not is_lerobot_dataset(cached) and _offline():
            raise InputNotFoundError(
                f"`{what}` is not set and the dataset {repo_id!r} is not in {cached} (HF_HUB_OFFLINE is set, so "
                "it is not downloaded); pass the local folder as `--" + what + "`"
            )
        return None
    root = Path(root).expanduser()
    if not root.exists():
        raise InputNotFoundError(f"`{what}`: folder {root} does not exist")
    if not root.is_dir():
        raise UsageError(f"`{what}`: {root} is a file, not a dataset folder")
    if not is_lerobot_dataset(root):
        raise UsageError(f"`{what}`: {root} is not a LeRobot dataset (it has no {DATASET_INFO})")
    return root


def _looks_local(path: str) -> bool:
    return (
        path.startswith(("/", "./", "../", "~", "\\"))
        or path in (".", "..")
        or path.count("/") > 1
        or "\\" in path
        or os.path.splitdrive(path)[0] != ""
    )


def require_local_or_hub_path(path: str | Path, what: str) -> str:
    """Check a `from_pretrained`-style location: an existing local folder, or a Hub repo id.

    Args:
        path: The value given (a folder or `<user>/<name>`).
        what: The option's name, for the message (e.g. "policy.path", "tactile_encoder_path").

    Returns:
        `path` as a string (unchanged).

    Raises:
        InputNotFoundError: `path` is meant as a local folder (absolute, relative with `./` or `../`, or
            with more than one `/`) and does not exist, or it could be a Hub id but the Hub is off and it is
            neither a local folder nor in the Hub cache.
        UsageError: `path` is empty, a file, or neither a folder nor a valid repo id.
    """
    text = str(path)
    if not text:
        raise UsageError(f"`{what}` is empty: give a local folder or a Hub repo id")
    local = Path(text).expanduser()
    if local.is_dir():
        return text
    if local.exists():
        raise UsageError(f"`{what}`: {local} is a file; give the folder that holds it")
    if _looks_local(text):
        raise InputNotFoundError(f"`{what}`: folder {local} does not exist")
    from huggingface_hub.utils import HFValidationError, validate_repo_id

    try:
        validate_repo_id(text)
    except HFValidationError:
        raise InputNotFoundError(
            f"`{what}`: {text!r} is neither an existing folder nor a Hub repo id (<user>/<name>)"
        ) from None
    if _offline():
        from huggingface_hub import scan_cache_dir

        try:
            cached = {repo.repo_id for repo in scan_cache_dir().repos}
        except Exception:  # noqa: BLE001 - no cache folder at all
            cached = set()
        if text not in cached:
            raise InputNotFoundError(
                f"`{what}`: folder {local} does not exist (and HF_HUB_OFFLINE is set, so {text!r} is not "
                "fetched from the Hub)"
            )
    return text


def policy_config_from_cli():
    """The `--policy.path=<checkpoint>` of this command line as LeRobot's `PreTrainedConfig` (with the
    command line's other `--policy.*` values applied and `pretrained_path` set), or None without one, the
    way `lerobot-eval` reads it; the path is checked first."""
    from lerobot.configs import parser
    from lerobot.configs.policies import PreTrainedConfig

    policy_path = parser.get_path_arg("policy")
    if not policy_path:
        return None
    require_local_or_hub_path(policy_path, "policy.path")
    cli_overrides = parser.get_cli_overrides("policy") or []
    config = PreTrainedConfig.from_pretrained(policy_path, cli_overrides=cli_overrides)
    config.pretrained_path = Path(policy_path)
    return config


def require_writable_dir(path: str | Path, what: str) -> Path:
    """Check that the folder `path` can be created or written to; returns it as a Path.

    The check is on `path` if it exists, else on its nearest existing parent, so nothing is created.

    Raises:
        NotWritableError: The folder (or the parent it would be created in) is read-only, or is a file.
    """
    path = Path(path).expanduser()
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise NotWritableError(f"`{what}`: {probe} is a file, so the folder {path} cannot be created")
    if not os.access(probe, os.W_OK | os.X_OK):
        if probe == path:
            raise NotWritableError(f"`{what}`: folder {path} is not writable")
        raise NotWritableError(f"`{what}`: cannot create {path}: folder {probe} is not writable")
    return path


def replace_dir(new: str | Path, dest: str | Path) -> None:
    """Put the complete folder `new` at `dest`, replacing what is there only once `new` is in place.

    `dest` (if any) is renamed aside, `new` renamed to `dest`, then the old folder is deleted; if the second
    rename fails, the old folder is renamed back. Both folders must be on the same file system.
    """
    new, dest = Path(new), Path(dest)
    if not dest.exists():
        os.rename(new, dest)
        return
    old = dest.with_name(f".{dest.name}.old-{os.getpid()}")
    shutil.rmtree(old, ignore_errors=True)
    os.rename(dest, old)
    try:
        os.rename(new, dest)
    except BaseException:
        os.rename(old, dest)
        raise
    shutil.rmtree(old, ignore_errors=True)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def remove_stale_temp_dirs(folder: str | Path, prefix: str, glob: bool = False) -> list[Path]:
    """Remove `<folder>/<prefix>-<pid>` entries whose process is gone (left by a killed run); returns them.

    With `glob`, `prefix` is a glob pattern (e.g. `".*.tmp"` for every `.<name>.tmp-<pid>`). An entry of a
    process that is still running (another run writing beside this one) is kept.
    """
    folder = Path(folder)
    removed = []
    if not folder.is_dir():
        return removed
    for path in folder.glob(f"{prefix}-*"):
        pid = path.name.rsplit("-", 1)[1] if glob else path.name[len(prefix) + 1 :]
        if not pid.isdigit() or int(pid) == os.getpid() or _pid_alive(int(pid)):
            continue
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
        removed.append(path)
    return removed


def recover_interrupted_replace(dest: str | Path) -> None:
    """Undo what a `replace_dir` killed half-way left beside `dest`.

    Its temporary copies of the old folder (`.<name>.old-<pid>`, of a process that is gone) are put back
    at `dest` when `dest` is missing (the kill came between the two renames), else deleted.
    """
    dest = Path(dest)
    prefix = f".{dest.name}.old"
    for path in sorted(dest.parent.glob(f"{prefix}-*")) if dest.parent.is_dir() else []:
        pid = path.name[len(prefix) + 1 :]
        if not pid.isdigit() or int(pid) == os.getpid() or _pid_alive(int(pid)):
            continue
        if not dest.exists():
            os.rename(path, dest)
        else:
            shutil.rmtree(path, ignore_errors=True)


def require_safetensors_file(path: str | Path, what: str) -> Path:
    """Check that `path` is a complete safetensors file before a loader reads it; returns it as a Path.

    Reads only the header: its length, its JSON, and that every tensor's byte range lies inside the file
    (a truncated or overwritten file fails here with its name, instead of safetensors' "invalid header
    length" without one).

    Raises:
        InputNotFoundError: The file does not exist.
        UsageError: The file is not a valid safetensors file (the message names it and says why).
    """
    import json
    import struct

    path = Path(path)
    if not path.is_file():
        raise InputNotFoundError(f"{what}: {path} does not exist")
    size = path.stat().st_size

    def bad(reason: str) -> UsageError:
        return UsageError(
            f"{what}: {path} is not a valid safetensors file ({reason}); it may be truncated or corrupt"
        )

    with open(path, "rb") as f:
        head = f.read(8)
        if len(head) < 8:
            raise bad(f"{size} bytes, shorter than the 8-byte header length")
        (header_len,) = struct.unpack("<Q", head)
        if header_len > size - 8:
            raise bad(f"header length {header_len} exceeds the file size {size}")
        try:
            header = json.loads(f.read(header_len))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise bad(f"header is not JSON: {e}") from None
    if not isinstance(header, dict):
        raise bad("header is not a JSON object")
    data_size = size - 8 - header_len
    for name, entry in header.items():
        if name == "__metadata__":
            continue
        offsets = entry.get("data_offsets") if isinstance(entry, dict) else None
        if not (
            isinstance(offsets, list) and len(offsets) == 2 and 0 <= offsets[0] <= offsets[1] <= data_size
        ):
            raise bad(f"tensor {name!r} lies outside the file's {data_size} data bytes")
    return path
