"""The sim protocol's pieces that need no training: budgets, execution modes, reuse, pooled intervals, and
its scheduling of the variants (with stand-in commands)."""

import importlib.util
import json
import sys
import threading
from pathlib import Path

import draccus
import pytest

from lerobot_lvtg.benchmark.sim_protocol import (
    EXTRA_VARIANTS,
    VARIANTS,
    ProtocolBudget,
    execution_args,
    pooled_completion,
)
from lerobot_lvtg.policies.act_lvtg.configuration_act_lvtg import ACTLVTGConfig
from lerobot_lvtg.utils.commands import run_command


def test_execution_modes_become_lvtg_sim_eval_overrides():
    # ACT's own execution: every dimension ensembled, or open loop; no reactive dimensions either way.
    assert execution_args("ensemble:0.01") == [
        "--policy.temporal_ensemble_coeff=0.01",
        "--policy.n_action_steps=1",
        "--policy.reactive_action_joints=[]",
    ]
    assert execution_args("steps:5") == [
        "--policy.temporal_ensemble_coeff=null",
        "--policy.n_action_steps=5",
        "--policy.reactive_action_joints=[]",
    ]
    for bad in ("steps:0", "steps:x", "chunks:3", "ensemble"):
        with pytest.raises(ValueError, match="execution mode"):
            execution_args(bad)


def test_budget_policy_args_carry_execution_and_relative_targets():
    args = ProtocolBudget(tasks=["wipe"], variants=["raw"]).policy_args()
    assert "--policy.temporal_ensemble_coeff=0.01" in args and "--policy.n_action_steps=1" in args
    assert '--policy.relative_action_joints=["gripper"]' in args
    assert '--policy.reactive_action_joints=["gripper"]' in args
    assert '--policy.action_loss_weights={"gripper": 4.0}' in args
    open_loop = ProtocolBudget(
        temporal_ensemble_coeff=None, n_action_steps=5, relative_action_joints=[], reactive_action_joints=[]
    )
    assert "--policy.temporal_ensemble_coeff=null" in open_loop.policy_args()
    assert "--policy.relative_action_joints=[]" in open_loop.policy_args()
    assert "--policy.reactive_action_joints=[]" in open_loop.policy_args()
    with pytest.raises(ValueError, match="reactive_action_joints"):
        ProtocolBudget(temporal_ensemble_coeff=None, n_action_steps=5)
    with pytest.raises(ValueError, match="n_action_steps=1"):
        ProtocolBudget(n_action_steps=5)
    with pytest.raises(ValueError, match="curve_points"):
        ProtocolBudget(train_steps=10, curve_points=3)


# Each variant's (tactile_mode, tactile_use_visual_embedding, tactile_tokens, tactile_encoder_finetune).
VARIANT_CONFIGS = {
    "none": ("none", True, "pooled", False),
    "raw": ("raw", True, "pooled", False),
    "pretrained": ("pretrained", True, "pooled", False),
    "pretrained_feature_map": ("pretrained", True, "feature_map", False),
    "pretrained_finetune": ("pretrained", True, "pooled", True),
    "pretrained_tactile_only": ("pretrained", False, "pooled", False),
}


def test_every_variant_is_the_act_lvtg_config_it_names():
    """Each variant's arguments, with the budget's, parse into the `act_lvtg` config that its name says."""
    assert set(VARIANT_CONFIGS) == {*VARIANTS, *EXTRA_VARIANTS}
    budget = ProtocolBudget()
    for variant, expected in VARIANT_CONFIGS.items():
        args = [*budget.policy_args(), *budget.variant_args(variant)]
        cfg = draccus.parse(ACTLVTGConfig, args=[a.replace("--policy.", "--", 1) for a in args])
        got = (
            cfg.tactile_mode,
            cfg.tactile_use_visual_embedding,
            cfg.tactile_tokens,
            cfg.tactile_encoder_finetune,
        )
        assert got == expected, variant


def test_run_command_reuses_an_existing_output(tmp_path):
    log = tmp_path / "log.txt"
    marker = tmp_path / "ran"
    cmd = [sys.executable, "-c", f"open({str(marker)!r}, 'w').write('x')"]
    assert run_command(cmd, log, reuse=tmp_path / "missing") > 0 and marker.exists()
    marker.unlink()
    assert run_command(cmd, log, reuse=log) == 0.0 and not marker.exists()
    assert "(reusing" in log.read_text()


def test_pooled_completion_sums_episodes_before_the_interval():
    pooled = pooled_completion(
        [{"episodes": 10, "completion_rate": 0.8}, {"episodes": 40, "completion_rate": 0.8}]
    )
    assert (pooled["successes"], pooled["episodes"]) == (40, 50)
    assert pooled["ci95"] == pytest.approx([0.6696, 0.8876], abs=1e-4)


def _fake_pipeline(monkeypatch, calls: list, both_training: threading.Barrier | None):
    """Stand-ins for the protocol's commands: each writes the output the next stage reads, and is recorded
    with its thread cap; with `both_training`, two trainings must run at the same time to get past it."""
    import lerobot_lvtg.benchmark.sim_protocol as protocol
    import lerobot_lvtg.policies.act_lvtg.evaluation as evaluation

    def fake_run_command(cmd, log, reuse=None, threads=None):
        if reuse is not None and Path(reuse).exists():  # as `run_command`: an existing output is kept
            return 0.0
        args = dict(a.removeprefix("--").split("=", 1) for a in cmd if a.startswith("--") and "=" in a)
        calls.append((cmd[2], threads))
        if cmd[2].endswith(("lvtg_train", "lerobot_train")):
            if both_training is not None:
                both_training.wait(timeout=30)  # BrokenBarrierError if the other variant is not training
            out = Path(args["output_dir"]) / "checkpoints"
            for step in range(int(args["save_freq"]), int(args["steps"]) + 1, int(args["save_freq"])):
                (out / f"{step:06d}" / "pretrained_model").mkdir(parents=True, exist_ok=True)
        elif cmd[2].endswith("lvtg_sim_eval"):
            policy = args.get("policy.path", args.get("controller", ""))
            rate = 0.1 * (len(policy) % 7)  # differs between checkpoints, the same in every run
            metrics = {"episodes": int(args["n_episodes"]), "completion_rate": rate}
            metrics.update(dict.fromkeys(("duration_s", "slip_count", "damage_count", "efficiency"), 0.0))
            Path(args["output_path"]).write_text(json.dumps(metrics))
        return 0.0

    monkeypatch.setattr(protocol, "run_command", fake_run_command)
    monkeypatch.setattr(
        evaluation, "evaluate_policy_offline", lambda ckpt, *a: {"checkpoint": Path(ckpt).name}
    )


@pytest.mark.parametrize("jobs", [1, 2])
def test_variants_run_concurrently_with_jobs_and_give_the_same_results(tmp_path, monkeypatch, jobs):
    from lerobot_lvtg.benchmark.sim_protocol import run_task_seed

    budget = ProtocolBudget(
        demos=2, heldout_demos=1, train_steps=4, curve_points=2, eval_episodes=2, curve_episodes=1,
        tasks=["fragile_grasp"], variants=["none", "raw"], execution_modes=["steps:1"], jobs=jobs,
    )  # fmt: skip
    reference_calls: list = []
    _fake_pipeline(monkeypatch, reference_calls, None)
    reference = run_task_seed("fragile_grasp", 0, ProtocolBudget(**{**budget.__dict__, "jobs": 1}),
                              tmp_path / "sequential", tmp_path / "log1")  # fmt: skip
    calls: list = []
    monkeypatch.setattr("os.cpu_count", lambda: 2)
    _fake_pipeline(monkeypatch, calls, threading.Barrier(2) if jobs == 2 else None)
    result = run_task_seed("fragile_grasp", 0, budget, tmp_path / "run", tmp_path / "log2")
    # Same measurements and order as the sequential run; paths aside, the same commands.
    assert list(result["rows"]) == ["none", "raw", "expert", "blind"]
    assert result["rows"] == reference["rows"] and result["execution"].keys() == {"raw"}
    assert [len(result["curves"][v]) for v in ("none", "raw")] == [2, 2]
    assert sorted(m for m, _ in calls) == sorted(m for m, _ in reference_calls)
    # With jobs=2 on 2 cores, both trainings (concurrent) are capped to one thread each; the scoring after
    # them gets one or, once the other variant is done, both; the demo generation and the baselines (before
    # and after the variants) are not capped.
    assert calls[:2] == [("lerobot_lvtg.scripts.lvtg_sim_generate", None)] * 2  # training, held-out demos
    assert len(calls) == 2 + 2 * (1 + 2) + 1 + 2  # generate, (train + 2 checkpoints) x 2, sweep, baselines
    trainings = [t for m, t in calls if m.endswith("lvtg_train")]
    assert trainings == ([1, 1] if jobs == 2 else [None, None])
    assert {t for _, t in calls[2:-2]} <= ({1, 2} if jobs == 2 else {None})
    assert [t for _, t in calls[-2:]] == [None, None]


def test_demo_noise_goes_to_the_training_demos_only_and_the_offline_error_reads_clean_held_out_demos(
    tmp_path, monkeypatch
):
    import lerobot_lvtg.benchmark.sim_protocol as protocol
    import lerobot_lvtg.policies.act_lvtg.evaluation as evaluation
    from lerobot_lvtg.benchmark.sim_protocol import run_task_seed

    _fake_pipeline(monkeypatch, [], None)
    commands, offline = [], []
    recorded = protocol.run_command
    monkeypatch.setattr(
        protocol, "run_command", lambda cmd, *a, **k: commands.append(cmd) or recorded(cmd, *a, **k)
    )
    monkeypatch.setattr(evaluation, "evaluate_policy_offline", lambda *args: offline.append(args[1:]) or {})
    noise = {"hand_x": 0.003, "gripper": 0.0001}
    budget = ProtocolBudget(
        demos=3, heldout_demos=2, train_steps=2, eval_episodes=1, tasks=["fragile_grasp"], variants=["raw"],
        demo_action_noise=noise, demo_action_noise_correlation=0.5,
    )  # fmt: skip
    run_task_seed("fragile_grasp", 1, budget, tmp_path, tmp_path / "log")
    generate = [dict(a[2:].split("=", 1) for a in c[3:]) for c in commands if c[2].endswith("sim_generate")]
    train, heldout = generate
    assert (train["dataset.num_episodes"], train["seed"]) == ("3", "100000")
    assert json.loads(train["action_noise_std"]) == noise and train["action_noise_correlation"] == "0.5"
    # The held-out seeds follow the training seeds, without noise; the policy is scored on them alone.
    assert (heldout["dataset.num_episodes"], heldout["seed"]) == ("2", "100003")
    assert "action_noise_std" not in heldout and heldout["dataset.root"] != train["dataset.root"]
    assert offline == [(heldout["dataset.repo_id"], Path(heldout["dataset.root"]), [0, 1])]
    (trained,) = [
        dict(a[2:].split("=", 1) for a in c[3:] if "=" in a) for c in commands if c[2].endswith("lvtg_train")
    ]
    assert trained["dataset.root"] == train["dataset.root"] and "dataset.episodes" not in trained


def test_dagger_rounds_continue_training_on_the_episodes_each_checkpoint_drove(tmp_path, monkeypatch):
    """With one DAgger round, 6 steps become 3 from scratch on the demos, `lvtg-sim-dagger` with their last
    checkpoint appending its episodes to the demos, and 3 more from that checkpoint on the grown set; the
    curve's checkpoints (every 2 steps) are read from whichever training made them."""
    import lerobot_lvtg.benchmark.sim_protocol as protocol
    import lerobot_lvtg.policies.act_lvtg.evaluation as evaluation
    from lerobot_lvtg.benchmark.sim_protocol import DAGGER_SEED, run_task_seed

    _fake_pipeline(monkeypatch, [], None)
    commands, offline = [], []
    recorded = protocol.run_command
    monkeypatch.setattr(
        protocol, "run_command", lambda cmd, *a, **k: commands.append(cmd) or recorded(cmd, *a, **k)
    )
    monkeypatch.setattr(evaluation, "evaluate_policy_offline", lambda ckpt, *a: offline.append(ckpt) or {})
    budget = ProtocolBudget(
        demos=2, heldout_demos=1, train_steps=6, curve_points=3, eval_episodes=1, curve_episodes=1,
        tasks=["fragile_grasp"], variants=["raw"], dagger_rounds=1, dagger_episodes=4,
    )  # fmt: skip
    result = run_task_seed("fragile_grasp", 2, budget, tmp_path, tmp_path / "log")
    parsed = [
        (c[2].rsplit(".", 1)[1], dict(a[2:].split("=", 1) for a in c[3:] if "=" in a)) for c in commands
    ]
    stages = [name for name, _ in parsed]
    assert stages[:5] == ["lvtg_sim_generate"] * 2 + ["lvtg_train", "lvtg_sim_dagger", "lvtg_train"]
    (_, demos), _, (_, first), (_, dagger), (_, second) = parsed[:5]
    root = tmp_path / "fragile_grasp_s2"
    first_last = root / "policy_raw" / "checkpoints" / "000003" / "pretrained_model"
    assert (first["policy.type"], first["steps"], first["dataset.root"]) == (
        "act_lvtg",
        "3",
        demos["dataset.root"],
    )
    assert first["save_freq"] == "1"  # gcd of the curve's spacing (2) and the round's length (3)
    assert dagger["policy.path"] == str(first_last) and dagger["base_dataset.root"] == demos["dataset.root"]
    assert (dagger["dataset.num_episodes"], dagger["seed"]) == ("4", str(DAGGER_SEED + 200_000))
    assert "policy.type" not in second and second["policy.path"] == str(first_last)
    assert (second["dataset.root"], second["steps"]) == (dagger["dataset.root"], "3")
    assert second["output_dir"] == str(root / "policy_raw_dagger1")
    expected = [
        root / "policy_raw" / "checkpoints" / "000002" / "pretrained_model",
        root / "policy_raw_dagger1" / "checkpoints" / "000001" / "pretrained_model",
        root / "policy_raw_dagger1" / "checkpoints" / "000003" / "pretrained_model",
    ]
    evaluated = [
        Path(args["policy.path"])
        for name, args in parsed
        if name == "lvtg_sim_eval" and "policy.path" in args
    ]
    assert evaluated == expected and offline == expected
    assert [point["step"] for point in result["curves"]["raw"]] == [2, 4, 6]
    with pytest.raises(ValueError, match="equal parts"):
        ProtocolBudget(train_steps=5, dagger_rounds=1)
    with pytest.raises(ValueError, match="dagger_episodes"):
        ProtocolBudget(dagger_rounds=1, dagger_episodes=0)


def test_expert_grip_control_reaches_every_command_the_expert_runs_in(tmp_path, monkeypatch):
    """The grip law goes to the demos, the held-out demos, the DAgger labels and the expert's row, not to
    the blind baseline or the trainings; a task whose expert has none (wipe) gets no option."""
    import lerobot_lvtg.benchmark.sim_protocol as protocol
    from lerobot_lvtg.benchmark.sim_protocol import run_task_seed

    _fake_pipeline(monkeypatch, [], None)
    commands = []
    recorded = protocol.run_command
    monkeypatch.setattr(
        protocol, "run_command", lambda cmd, *a, **k: commands.append(cmd) or recorded(cmd, *a, **k)
    )
    budget = ProtocolBudget(
        demos=2, heldout_demos=1, train_steps=2, eval_episodes=1, tasks=["fragile_grasp", "wipe"],
        variants=["raw"], dagger_rounds=1, dagger_episodes=1, expert_grip_control="servo",
    )  # fmt: skip
    run_task_seed("fragile_grasp", 0, budget, tmp_path, tmp_path / "log")
    with_option = [
        (c[2].rsplit(".", 1)[1], next((a for a in c if a.startswith("--controller=")), None))
        for c in commands
        if "--expert_grip_control=servo" in c
    ]
    assert with_option == [
        ("lvtg_sim_generate", None),
        ("lvtg_sim_generate", None),
        ("lvtg_sim_dagger", None),
        ("lvtg_sim_eval", "--controller=expert"),
    ]
    assert budget.expert_args("wipe") == []
    with pytest.raises(ValueError, match="expert_grip_control.*'bang_bang'"):
        ProtocolBudget(expert_grip_control="bang_bang")


def test_core_share_gives_the_idle_cores_to_the_variants_still_running():
    from lerobot_lvtg.benchmark.sim_protocol import CoreShare

    share = CoreShare(cores=2, jobs=2, variants=3)
    assert share.threads() == 1  # two variants at a time, one core each
    share.finished()
    assert share.threads() == 1  # the third variant started beside the one still running
    share.finished()
    assert share.threads() == 2  # the last one alone
    assert CoreShare(cores=16, jobs=2, variants=2).threads() == 8
    assert CoreShare(cores=2, jobs=1, variants=3).threads() is None


def test_budget_passes_the_relative_action_anchor_and_checks_it():
    anchored = ProtocolBudget(relative_action_anchor="previous_action")
    assert "--policy.relative_action_anchor=previous_action" in anchored.policy_args()
    assert "--policy.relative_action_anchor=state" in ProtocolBudget().policy_args()
    with pytest.raises(ValueError, match="`relative_action_anchor` must be one of"):
        ProtocolBudget(relative_action_anchor="chunk_start")
    with pytest.raises(ValueError, match="anchors the `relative_action_joints`, which are empty"):
        ProtocolBudget(relative_action_anchor="previous_action", relative_action_joints=[])


def test_budget_passes_the_offsets_centring_and_checks_it():
    assert (
        "--policy.relative_action_centred=false"
        in ProtocolBudget(relative_action_centred=False).policy_args()
    )
    assert "--policy.relative_action_centred=true" in ProtocolBudget().policy_args()
    with pytest.raises(ValueError, match="`relative_action_centred=false` standardises"):
        ProtocolBudget(relative_action_centred=False, relative_action_joints=[])


def test_budget_passes_the_previous_action_token_and_checks_it():
    assert "--policy.previous_action_token=true" in ProtocolBudget(previous_action_token=True).policy_args()
    assert "--policy.previous_action_token=false" in ProtocolBudget().policy_args()
    with pytest.raises(ValueError, match="`previous_action_token=true` encodes the previous command"):
        ProtocolBudget(previous_action_token=True, relative_action_joints=[])


def test_budget_passes_the_weight_average_and_checks_it():
    assert "--policy.ema_decay=0.999" in ProtocolBudget(ema_decay=0.999).policy_args()
    assert "--policy.ema_decay=null" in ProtocolBudget().policy_args()
    with pytest.raises(ValueError, match="`ema_decay` must lie strictly between 0 and 1"):
        ProtocolBudget(ema_decay=1.5)
    assert "--policy.ema_warmup_power=0.9" in ProtocolBudget(ema_warmup_power=0.9).policy_args()
    with pytest.raises(ValueError, match="`ema_warmup_power` must lie in"):
        ProtocolBudget(ema_warmup_power=0.0)


def test_budget_gives_the_int8_encoder_to_the_frozen_encoder_variants_only():
    budget = ProtocolBudget(variants=[*VARIANTS, *EXTRA_VARIANTS], inference_int8_encoder="all")
    with_int8 = {
        v for v in budget.variants if "--policy.inference_int8_encoder=all" in budget.variant_args(v)
    }
    assert with_int8 == {"pretrained", "pretrained_feature_map", "pretrained_tactile_only"}
    assert not any("int8" in a for v in budget.variants for a in ProtocolBudget().variant_args(v))
    with pytest.raises(ValueError, match="`inference_int8_encoder` must be one of"):
        ProtocolBudget(inference_int8_encoder="int4")


def _bench_presets() -> dict:
    """`PRESETS` of benchmarks/bench_sim_protocol.py (a script, not a module of the package)."""
    path = Path(__file__).parents[2] / "benchmarks" / "bench_sim_protocol.py"
    spec = importlib.util.spec_from_file_location("bench_sim_protocol", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.PRESETS


def test_every_benchmark_preset_is_a_budget_whose_policies_parse():
    """A misspelt key or an inconsistent setting in a preset fails here, not an hour into a run."""
    configs = {}
    for name, preset in _bench_presets().items():
        budget = ProtocolBudget(**preset)
        args = [a.replace("--policy.", "--", 1) for a in budget.policy_args()]
        configs[name] = draccus.parse(ACTLVTGConfig, args=args)
        assert configs[name].chunk_size == budget.chunk_size, name
    pour = configs["cpu_pour"]
    assert (pour.relative_action_anchor, pour.relative_action_centred) == ("previous_action", False)
    assert (pour.ema_decay, pour.ema_warmup_power) == (0.9995, 0.9)


def test_reuse_reads_back_the_offline_scores_instead_of_recomputing_them(tmp_path, monkeypatch):
    import lerobot_lvtg.benchmark.sim_protocol as protocol
    import lerobot_lvtg.policies.act_lvtg.evaluation as evaluation

    budget = ProtocolBudget(
        demos=2, heldout_demos=1, train_steps=4, curve_points=2, eval_episodes=2, curve_episodes=1,
        tasks=["fragile_grasp"], variants=["raw"], reuse=True,
    )  # fmt: skip
    _fake_pipeline(monkeypatch, [], None)
    scored: list[str] = []

    def counting_offline(ckpt, *args):
        scored.append(Path(ckpt).parent.name)
        return {"checkpoint": Path(ckpt).parent.name, "gripper_mae": 0.001 * len(scored)}

    monkeypatch.setattr(evaluation, "evaluate_policy_offline", counting_offline)
    first = protocol.run_task_seed("fragile_grasp", 0, budget, tmp_path, tmp_path / "log")
    assert scored == ["000002", "000004"]
    again = protocol.run_task_seed("fragile_grasp", 0, budget, tmp_path, tmp_path / "log")
    assert scored == ["000002", "000004"]  # nothing scored a second time
    assert [c["offline"] for c in again["curves"]["raw"]] == [c["offline"] for c in first["curves"]["raw"]]
    fresh = ProtocolBudget(**{**budget.__dict__, "reuse": False})
    protocol.run_task_seed("fragile_grasp", 0, fresh, tmp_path, tmp_path / "log")
    assert scored == ["000002", "000004", "000002", "000004"]  # without --reuse, scored again
