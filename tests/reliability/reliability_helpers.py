"""Helpers of the bad-input tests (imported by name: `from reliability_helpers import tree_checksums`)."""

import hashlib
import os
from pathlib import Path


def tree_checksums(root: Path) -> dict[str, str]:
    """Relative path -> sha256 of every file, and "<dir>" for every folder, under `root` (hidden ones too)."""
    root = Path(root)
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for d in dirnames:
            out[str(Path(dirpath, d).relative_to(root))] = "<dir>"
        for f in filenames:
            path = Path(dirpath, f)
            out[str(path.relative_to(root))] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out
