"""Headless OpenGL for MuJoCo: choose the backend before `import mujoco` (MuJoCo reads MUJOCO_GL on import).

Rendering needs Mesa's software OpenGL from Debian: ``libosmesa6`` (MUJOCO_GL=osmesa) or
``libegl1 libgl1-mesa-dri`` (MUJOCO_GL=egl). With MUJOCO_GL unset, OSMesa is used when its library is
installed, else EGL; a user's own MUJOCO_GL is never overridden.
"""

from __future__ import annotations

import ctypes.util
import os


def default_gl_backend() -> str:
    """OSMesa if its library is installed, else EGL (both are Mesa software renderers on a CPU box)."""
    return "osmesa" if ctypes.util.find_library("OSMesa") else "egl"


def ensure_gl_backend() -> str:
    """Set MUJOCO_GL (and LP_NUM_THREADS) if unset; call before the first `import mujoco`. Returns MUJOCO_GL."""
    if not os.environ.get("MUJOCO_GL"):
        os.environ["MUJOCO_GL"] = default_gl_backend()
    # llvmpipe without its worker threads is fastest for the sim's small (<= 128 px) images (measured +35 %
    # env throughput); a user's setting wins.
    os.environ.setdefault("LP_NUM_THREADS", "0")
    return os.environ["MUJOCO_GL"]
