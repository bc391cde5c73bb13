"""Running the package's commands as subprocesses, as a user would type them (the protocol, the demo)."""

import os
import subprocess
import time
from pathlib import Path

from lerobot.utils.constants import CHECKPOINTS_DIR, LAST_CHECKPOINT_LINK, PRETRAINED_MODEL_DIR

from lerobot_lvtg.utils.scheduling import demote_realtime_threads


def last_pretrained_model(output_dir: str | Path) -> Path:
    """`<output_dir>/checkpoints/last/pretrained_model`: the final model of `lerobot-train` or `lvtg-pretrain`."""
    return Path(output_dir) / CHECKPOINTS_DIR / LAST_CHECKPOINT_LINK / PRETRAINED_MODEL_DIR


def run_command(
    cmd: list[str],
    log: Path,
    reuse: Path | None = None,
    threads: int | None = None,
    extra_env: dict[str, str] | None = None,
) -> float:
    """Run one pipeline command offline, appending its output to `log`; returns its wall time (s).

    With `reuse`, an existing output path: the command is not run (logged), and 0.0 is returned. `threads`
    caps the command's torch/OpenMP threads (None: the library defaults, one per core). `extra_env` adds
    environment variables. A failure raises with the log's last lines.
    """
    if reuse is not None and reuse.exists():
        with open(log, "a") as f:
            f.write(f"$ (reusing {reuse}) " + " ".join(cmd) + "\n")
        return 0.0
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", **(extra_env or {})}
    if threads is not None:
        env.update(OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    demote_realtime_threads()  # a child inherits its parent thread's policy (`utils/scheduling.py`)
    t0 = time.perf_counter()
    with open(log, "a") as f:  # O_APPEND: commands running at the same time share the log safely
        f.write("$ " + " ".join(cmd) + "\n")
        f.flush()
        out = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=env)
    if out.returncode != 0:
        tail = "\n".join(Path(log).read_text(errors="replace").splitlines()[-30:])
        raise RuntimeError(f"command failed (rc={out.returncode}), see {log}: {' '.join(cmd)}\n{tail}")
    return time.perf_counter() - t0
