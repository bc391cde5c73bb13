"""Data parallel `lvtg-pretrain`: 2 CPU processes (gloo) on global batch B == 1 process on the same B.

The processes are started the way `accelerate launch` / torchrun start them (RANK, WORLD_SIZE, LOCAL_RANK,
MASTER_ADDR, MASTER_PORT in the environment), and run the real `pretrain`, whose `Accelerator` then sets
up a gloo process group. Step 1's loss checks the gathered global-batch negatives; step 2's checks that the
averaged gradients equal the single-process ones (it is computed with the updated weights).
"""

import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from tiny_pretrain import tiny_pretrain_config

from lerobot_lvtg.encoder.training import pretrain

WORKER = textwrap.dedent(
    """
    import json, sys
    import torch
    torch.set_num_threads(1)
    sys.path.insert(0, {tests_dir!r})
    from tiny_pretrain import tiny_pretrain_config
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot_lvtg.encoder.loss import distributed_world
    from lerobot_lvtg.encoder.training import pretrain

    dataset = LeRobotDataset({repo_id!r}, root={root!r})
    result = pretrain(tiny_pretrain_config(dataset, {out!r}, steps=2, save_freq=0))
    rank, world = distributed_world()
    with open({out!r} + f".rank{{rank}}.json", "w") as f:
        json.dump({{"world": world, "losses": result.losses}}, f)
    """
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_process_loss_equals_single_process_loss(synthetic_dataset, tmp_path):
    single = pretrain(tiny_pretrain_config(synthetic_dataset, tmp_path / "single", steps=2, save_freq=0))
    out = str(tmp_path / "ddp")
    script = tmp_path / "worker.py"
    script.write_text(
        WORKER.format(
            tests_dir=os.path.dirname(__file__),
            repo_id=synthetic_dataset.repo_id,
            root=str(synthetic_dataset.root),
            out=out,
        )
    )
    port = _free_port()
    procs = []
    for rank in range(2):
        env = dict(os.environ, RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE="2", LOCAL_WORLD_SIZE="2")
        env.update(
            MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), OMP_NUM_THREADS="1", CUDA_VISIBLE_DEVICES=""
        )
        procs.append(
            subprocess.Popen([sys.executable, str(script)], env=env, stderr=subprocess.PIPE, text=True)
        )
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err[-3000:]
    for rank in range(2):
        got = json.loads(Path(f"{out}.rank{rank}.json").read_text())
        assert got["world"] == 2
        losses = {int(k): v for k, v in got["losses"].items()}
        assert losses[1] == pytest.approx(single.losses[1], rel=1e-6, abs=1e-6)
        assert losses[2] == pytest.approx(single.losses[2], rel=1e-5, abs=1e-5)
