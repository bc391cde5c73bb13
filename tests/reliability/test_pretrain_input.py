"""`lvtg-pretrain` / `lvtg-eval-encoder`: a missing dataset or encoder folder is named, a corrupt
`model.safetensors` is named, a killed checkpoint write's temp folder is removed on resume, and earlier
evaluation results are not overwritten silently."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from lerobot.utils.constants import CHECKPOINTS_DIR, LAST_CHECKPOINT_LINK, PRETRAINED_MODEL_DIR
from reliability_helpers import tree_checksums

sys.path.insert(0, str(Path(__file__).parents[1] / "encoder"))
from tiny_pretrain import tiny_pretrain_config  # noqa: E402

from lerobot_lvtg.encoder.training import pretrain  # noqa: E402
from lerobot_lvtg.scripts import lvtg_eval_encoder, lvtg_pretrain  # noqa: E402


@pytest.fixture(autouse=True)
def _single_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def run_at_step_2(synthetic_dataset, tmp_path_factory) -> Path:
    """A tiny pretraining run stopped after its first checkpoint (step 2 of 4)."""
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("pre") / "run"
    pretrain(tiny_pretrain_config(synthetic_dataset, out), stop_after_step=2)
    return out


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def _encoder_args(dataset, encoder, out) -> list[str]:
    return [f"--dataset.repo_id={dataset.repo_id}", f"--dataset.root={dataset.root}", f"--encoder_path={encoder}",
            f"--output_dir={out}", "--eval.num_candidates=8", "--eval.plot=false"]  # fmt: skip


def test_pretrain_missing_dataset_root_is_named_and_not_created(tmp_path, run_cli):
    missing = tmp_path / "no_dataset"
    before = tree_checksums(tmp_path)
    code, last, out = run_cli(
        lvtg_pretrain.main, "--dataset.repo_id=local/x", f"--dataset.root={missing}",
        f"--output_dir={tmp_path / 'out'}", "--wandb.enable=false",
    )  # fmt: skip
    assert code == 2 and last == f"lvtg-pretrain: error: `dataset.root`: folder {missing} does not exist"
    assert "huggingface.co" not in out and "OfflineModeIsEnabled" not in out
    assert tree_checksums(tmp_path) == before


def test_resume_from_a_corrupt_model_file_names_it(run_at_step_2, synthetic_dataset, tmp_path, run_cli):
    out = tmp_path / "run"
    shutil.copytree(run_at_step_2, out, symlinks=True)
    model = out / CHECKPOINTS_DIR / "000002" / PRETRAINED_MODEL_DIR / "model.safetensors"
    model.write_bytes(model.read_bytes()[:100])  # truncated
    before = tree_checksums(tmp_path)
    cfg = tiny_pretrain_config(synthetic_dataset, out, resume=True)
    code, last, _ = run_cli(lambda: pretrain(cfg), name="lvtg-pretrain")
    assert code == 2 and str(model.resolve()) in last
    assert "not a valid safetensors file" in last
    assert tree_checksums(tmp_path) == before


def test_resume_removes_a_killed_checkpoint_write(run_at_step_2, synthetic_dataset, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(run_at_step_2, out, symlinks=True)
    leftover = out / CHECKPOINTS_DIR / f".000004.tmp-{_dead_pid()}"
    (leftover / PRETRAINED_MODEL_DIR).mkdir(parents=True)
    (leftover / PRETRAINED_MODEL_DIR / "model.safetensors").write_bytes(b"half")
    running = out / CHECKPOINTS_DIR / f".000004.tmp-{_dead_pid()}-not-a-pid"
    running.mkdir()  # not `<prefix>-<pid>`: kept
    pretrain(tiny_pretrain_config(synthetic_dataset, out, resume=True))
    names = sorted(p.name for p in (out / CHECKPOINTS_DIR).iterdir())
    assert names == sorted(["000002", "000004", LAST_CHECKPOINT_LINK, running.name])


def test_eval_encoder_missing_encoder_folder_is_named(synthetic_dataset, tmp_path, run_cli):
    missing = tmp_path / "ckpt" / "pretrained_model"
    before = tree_checksums(tmp_path)
    code, last, out = run_cli(
        lvtg_eval_encoder.main, *_encoder_args(synthetic_dataset, missing, tmp_path / "ev")
    )
    assert code == 2 and last == f"lvtg-eval-encoder: error: `encoder_path`: folder {missing} does not exist"
    assert "HFValidationError" not in out and "Repo id" not in out
    assert tree_checksums(tmp_path) == before


def test_eval_encoder_corrupt_model_file_is_named(run_at_step_2, synthetic_dataset, tmp_path, run_cli):
    encoder = tmp_path / "encoder"
    shutil.copytree(run_at_step_2 / CHECKPOINTS_DIR / "000002" / PRETRAINED_MODEL_DIR, encoder)
    model = encoder / "model.safetensors"
    model.write_bytes(b"\xff" * 64)  # header length far beyond the file
    before = tree_checksums(tmp_path)
    code, last, _ = run_cli(
        lvtg_eval_encoder.main, *_encoder_args(synthetic_dataset, encoder, tmp_path / "ev")
    )
    assert code == 2 and str(model) in last and "header length" in last
    assert tree_checksums(tmp_path) == before


def test_eval_encoder_refuses_to_overwrite_earlier_results(
    run_at_step_2, synthetic_dataset, tmp_path, run_cli
):
    encoder = run_at_step_2 / CHECKPOINTS_DIR / "000002" / PRETRAINED_MODEL_DIR
    ev = tmp_path / "ev"
    assert run_cli(lvtg_eval_encoder.main, *_encoder_args(synthetic_dataset, encoder, ev))[0] == 0
    before = tree_checksums(tmp_path)
    code, last, _ = run_cli(lvtg_eval_encoder.main, *_encoder_args(synthetic_dataset, encoder, ev))
    assert code == 2 and str(ev / "eval_encoder.json") in last and "--overwrite=true" in last
    assert tree_checksums(tmp_path) == before
    code, _, out = run_cli(
        lvtg_eval_encoder.main, *_encoder_args(synthetic_dataset, encoder, ev), "--overwrite=true"
    )
    assert code == 0 and f"Replacing the earlier results in {ev}" in out
