"""`act_lvtg` "pretrained" mode: the frozen LVTG encoder's embeddings as extra tokens."""

import copy

import pytest
import torch
from act_lvtg_helpers import TACTILE_KEYS, random_batch, tiny_lvtg_config
from lerobot.utils.constants import OBS_STATE

from lerobot_lvtg.datasets.synthetic import FRONT_KEY, TACTILE_LEFT_KEY
from lerobot_lvtg.encoder.configuration_lvtg_encoder import LVTGEncoderConfig
from lerobot_lvtg.encoder.modeling_lvtg_encoder import LVTGEncoder
from lerobot_lvtg.policies.act_lvtg.modeling_act_lvtg import ACTLVTGPolicy
from lerobot_lvtg.policies.act_lvtg.steps_act_lvtg import raw_input_key


def _save_encoder(path, **overrides):
    torch.manual_seed(0)
    cfg = LVTGEncoderConfig(
        **{"visual_key": FRONT_KEY, "tactile_keys": TACTILE_KEYS, "embed_dim": 16, **overrides}
    )
    encoder = LVTGEncoder(cfg, load_backbone_weights=False)
    d = cfg.state_dim
    encoder.set_normalization(state_mean=torch.linspace(-1, 1, d), state_std=torch.full((d,), 2.0))
    encoder.save_pretrained(path)
    return encoder


@pytest.fixture(scope="module")
def encoder_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("lvtg_encoder")
    _save_encoder(path)
    return path


@pytest.fixture(scope="module")
def pretrained_policy(encoder_dir):
    """One policy for the read-only tests (building ResNets is the slow part); copy it to modify it."""
    torch.manual_seed(0)
    return ACTLVTGPolicy(tiny_lvtg_config(tactile_mode="pretrained", tactile_encoder_path=str(encoder_dir)))


def _with_raw_inputs(batch):
    # What the preprocessor's `lvtg_keep_raw_inputs` step adds (tested in test_act_lvtg_processor.py).
    return {**batch, raw_input_key(FRONT_KEY): batch[FRONT_KEY], raw_input_key(OBS_STATE): batch[OBS_STATE]}


def test_pretrained_tokens_are_the_frozen_embeddings(encoder_dir, pretrained_policy):
    policy = pretrained_policy
    assert policy.config.tactile_encoder_config["embed_dim"] == 16  # recorded for offline reloading
    branch = policy.model.tactile_branch
    batch = _with_raw_inputs(random_batch())
    policy.eval()
    tokens, pos, is_tactile = branch(batch)
    # Independent expectation: the saved encoder, loaded on its own, then the branch's projections.
    reference = LVTGEncoder.from_pretrained(encoder_dir).eval()
    t = reference.encode_tactile({k: batch[k] for k in TACTILE_KEYS}, batch[OBS_STATE])
    v = reference.encode_visual(batch[FRONT_KEY])
    torch.testing.assert_close(tokens[0], branch.tactile_proj(t))
    torch.testing.assert_close(tokens[1], branch.visual_proj(v))
    assert tokens.shape == (2, 3, 32) and pos.shape == (2, 1, 32) and is_tactile.tolist() == [True, False]


def test_encoder_is_frozen_and_gets_no_gradient(pretrained_policy):
    policy = copy.deepcopy(pretrained_policy)
    encoder = policy.model.tactile_branch.encoder
    before = copy.deepcopy(encoder.state_dict())
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-2)
    policy.train()
    assert not encoder.training  # stays in eval mode: no batch-norm statistics update
    loss, _ = policy.forward(_with_raw_inputs(random_batch()))
    loss.backward()
    optimizer.step()
    assert all(p.grad is None for p in encoder.parameters())
    assert not any(p.requires_grad for p in encoder.parameters())
    for key, value in encoder.state_dict().items():
        assert torch.equal(value, before[key]), key
    assert policy.model.tactile_branch.tactile_proj.weight.grad is not None


def test_checkpoint_reload_never_reads_the_encoder_path(pretrained_policy, tmp_path):
    policy = pretrained_policy
    policy.save_pretrained(tmp_path / "ckpt")
    # Point the saved config at a Hub id that cannot be fetched offline: loading must not try.
    import json

    config_file = tmp_path / "ckpt" / "config.json"
    saved = json.loads(config_file.read_text())
    saved["tactile_encoder_path"] = "nobody/does-not-exist"
    config_file.write_text(json.dumps(saved))
    loaded = ACTLVTGPolicy.from_pretrained(tmp_path / "ckpt")
    batch = _with_raw_inputs(random_batch())
    policy.eval()
    torch.testing.assert_close(loaded.predict_action_chunk(batch), policy.predict_action_chunk(batch))


def test_feature_map_tokens_and_no_visual_token(encoder_dir):
    policy = ACTLVTGPolicy(
        tiny_lvtg_config(
            tactile_mode="pretrained",
            tactile_encoder_path=str(encoder_dir),
            tactile_tokens="feature_map",
            tactile_use_visual_embedding=False,
        )
    )
    tokens, pos, is_tactile = policy.model.tactile_branch(_with_raw_inputs(random_batch()))
    # One t token + 2x2 layer-4 cells of each 48x64 finger.
    assert tokens.shape[0] == 1 + 2 * 4 and bool(is_tactile.all())


def test_without_the_visual_embedding_the_rgb_frame_is_encoded_once(encoder_dir, monkeypatch):
    """With `tactile_use_visual_embedding=false` only ACT's backbone sees the RGB frame: f_v never runs, and
    the tactile token is the frozen t alone."""
    policy = ACTLVTGPolicy(
        tiny_lvtg_config(
            tactile_mode="pretrained",
            tactile_encoder_path=str(encoder_dir),
            tactile_use_visual_embedding=False,
        )
    ).eval()
    visual_calls = []
    original = LVTGEncoder.visual_features
    monkeypatch.setattr(
        LVTGEncoder,
        "visual_features",
        lambda self, rgb: visual_calls.append(rgb.shape) or original(self, rgb),
    )
    batch = _with_raw_inputs(random_batch())
    with torch.no_grad():
        policy.predict_action_chunk(batch)
        tokens, _, is_tactile = policy.model.tactile_branch(batch)
    assert visual_calls == [] and tokens.shape[0] == 1 and bool(is_tactile.all())
    branch = policy.model.tactile_branch
    expected = branch.tactile_proj(
        branch.encoder.encode_tactile({k: batch[k] for k in TACTILE_KEYS}, batch[raw_input_key(OBS_STATE)])
    )
    torch.testing.assert_close(tokens[0], expected, atol=1e-4, rtol=1e-4)


def test_feature_cache_matches_uncached(pretrained_policy):
    policy = copy.deepcopy(pretrained_policy)
    branch = policy.model.tactile_branch
    branch.cache_features = True
    batch = _with_raw_inputs(random_batch())
    batch["index"] = torch.tensor([10, 11, 12])
    policy.train()
    calls = []
    original = branch._embed
    branch._embed = lambda b: calls.append(len(b[OBS_STATE])) or original(b)
    first = branch.embeddings(batch)
    # A batch that shares two frames and brings one new one: only the new one is encoded.
    shuffled = {k: (v[[2, 0, 1]] if isinstance(v, torch.Tensor) and v.ndim else v) for k, v in batch.items()}
    shuffled["index"] = torch.tensor([12, 10, 99])
    second = branch.embeddings(shuffled)
    assert calls == [3, 1]
    torch.testing.assert_close(second[:2], first[[2, 0]])
    branch._embed = original
    torch.testing.assert_close(second, branch._embed(shuffled))


def test_encoder_with_other_tactile_keys_is_rejected_naming_the_key(tmp_path):
    _save_encoder(tmp_path / "enc", tactile_keys=[TACTILE_LEFT_KEY])
    cfg = tiny_lvtg_config(tactile_mode="pretrained", tactile_encoder_path=str(tmp_path / "enc"))
    with pytest.raises(ValueError, match="observation.images.tactile_right"):
        ACTLVTGPolicy(cfg)


@pytest.mark.parametrize(
    ("overrides", "config_kw", "match"),
    [
        ({}, {"tactile_embed_dim": 256}, "embed_dim=16"),
        ({"state_dim": 6}, {}, r"observation.state.*size 6"),
        ({"visual_key": "observation.images.wrist"}, {}, "observation.images.wrist"),
    ],
    ids=["embed_dim", "state_dim", "visual_key"],
)
def test_mismatched_encoder_config_is_rejected_naming_the_key(overrides, config_kw, match):
    # The same checks run when a checkpoint rebuilds its encoder from the recorded config.
    enc_cfg = LVTGEncoderConfig(
        **{"visual_key": FRONT_KEY, "tactile_keys": TACTILE_KEYS, "embed_dim": 16, **overrides}
    )
    cfg = tiny_lvtg_config(tactile_mode="pretrained", tactile_encoder_config=enc_cfg.to_dict(), **config_kw)
    with pytest.raises(ValueError, match=match):
        ACTLVTGPolicy(cfg)


def test_pretrained_mode_through_lerobot_factories(tmp_path, synthetic_dataset):
    """make_policy + make_pre_post_processors on the synthetic dataset, as lerobot-train runs them."""
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from lerobot.utils.constants import ACTION

    from lerobot_lvtg.datasets.tactile_calibration import load_dataset_calibrations

    calibrations = load_dataset_calibrations(synthetic_dataset.root)
    hashes = {f"observation.images.{name}": c.content_hash() for name, c in calibrations.items()}
    _save_encoder(tmp_path / "enc", tactile_calibration_hashes=hashes)
    cfg = tiny_lvtg_config(tactile_mode="pretrained", tactile_encoder_path=str(tmp_path / "enc"))
    cfg.input_features = {}  # inferred from the dataset, as in lerobot-train
    policy = make_policy(cfg, ds_meta=synthetic_dataset.meta)
    pre, post = make_pre_post_processors(cfg, dataset_stats=synthetic_dataset.meta.stats)
    assert "TactileEnhanceStep" in [type(s).__name__ for s in pre.steps]
    item = synthetic_dataset[60]
    batch = {k: v for k, v in item.items() if k.startswith("observation.")}
    batch[ACTION] = item[ACTION][None].repeat(5, 1)  # a chunk of 5
    batch["action_is_pad"] = torch.zeros(5, dtype=torch.bool)
    batch = {k: v[None] for k, v in batch.items()}
    loss, parts = policy.forward(pre(batch))
    assert torch.isfinite(loss) and "l1_loss" in parts
    action = post(policy.select_action(pre({k: v for k, v in batch.items() if k.startswith("observation.")})))
    assert action.shape == (1, 7)

    # An encoder trained with another calibration would see other enhanced frames: refused, naming the key.
    _save_encoder(tmp_path / "enc2", tactile_calibration_hashes={**hashes, TACTILE_LEFT_KEY: "0" * 64})
    cfg2 = tiny_lvtg_config(tactile_mode="pretrained", tactile_encoder_path=str(tmp_path / "enc2"))
    cfg2.input_features = {}
    make_policy(cfg2, ds_meta=synthetic_dataset.meta)
    with pytest.raises(ValueError, match="observation.images.tactile_left"):
        make_pre_post_processors(cfg2, dataset_stats=synthetic_dataset.meta.stats)


def test_folded_encoder_is_not_saved_and_follows_loaded_weights(encoder_dir, pretrained_policy):
    policy = copy.deepcopy(pretrained_policy).eval()
    branch = policy.model.tactile_branch
    batch = _with_raw_inputs(random_batch())
    branch(batch)  # builds the folded copy
    assert branch._folded is not None
    assert set(policy.state_dict()) == set(pretrained_policy.state_dict())  # the copy is not in checkpoints
    # Load other encoder weights: the tokens must follow them, not a stale folded copy.
    state = policy.state_dict()
    key = "model.tactile_branch.encoder.g_t.weight"
    state[key] = state[key] * 2.0
    policy.load_state_dict(state)
    assert branch._folded is None
    reference = LVTGEncoder.from_pretrained(encoder_dir).eval()
    reference.g_t.weight.data.mul_(2.0)
    t = reference.encode_tactile({k: batch[k] for k in TACTILE_KEYS}, batch[OBS_STATE])
    torch.testing.assert_close(branch(batch)[0][0], branch.tactile_proj(t), atol=1e-5, rtol=1e-4)


def test_folded_encoder_follows_the_inference_layout(pretrained_policy):
    """In CPU eval mode the folded copy is channels-last, with the embeddings of the default layout."""
    policy = copy.deepcopy(pretrained_policy)
    branch = policy.model.tactile_branch
    batch = _with_raw_inputs(random_batch())
    policy.train()
    default = branch._embed(batch)
    assert branch.inference_encoder().f_v.conv1.weight.is_contiguous()
    policy.eval()
    weight = branch.inference_encoder().f_v.conv1.weight
    assert weight.is_contiguous(memory_format=torch.channels_last) and not weight.is_contiguous()
    torch.testing.assert_close(branch._embed(batch), default, atol=1e-5, rtol=1e-5)


def test_bfloat16_trunks_run_the_folded_encoder_in_bfloat16(pretrained_policy, monkeypatch):
    """`inference_bfloat16_trunks`: in CPU eval mode the folded copy's f_v and f_t run as bfloat16 copies and
    the embeddings stay close to float32's; the stored encoder is untouched."""
    monkeypatch.setattr("lerobot_lvtg.policies.act_lvtg.modeling_act_lvtg.bfloat16_supported", lambda: True)
    policy = copy.deepcopy(pretrained_policy)
    policy.config.inference_bfloat16_trunks = True
    branch = policy.model.tactile_branch
    branch.bfloat16_trunks, branch._folded = True, None
    batch = _with_raw_inputs(random_batch())
    policy.eval()
    reference = copy.deepcopy(pretrained_policy).eval()
    with policy._inference_convolutions():
        embeddings = branch._embed(batch)
    folded = branch.inference_encoder()
    for trunk in (folded.f_v, folded.f_t):
        fast = trunk.__dict__["_bfloat16_inference_copy"][0]
        assert next(fast.parameters()).dtype == torch.bfloat16
    expected = reference.model.tactile_branch._embed(batch)
    assert embeddings.dtype == torch.float32 and not torch.equal(embeddings, expected)
    torch.testing.assert_close(embeddings, expected, atol=0.02, rtol=0.0)
    assert type(branch.encoder.f_v) is type(reference.model.tactile_branch.encoder.f_v)
    # Built under `torch.inference_mode` (as `lerobot-eval` and `lvtg-sim-eval` call the policy), the
    # folded copy holds inference tensors, which have no version counter: the same embeddings.
    branch._folded = None
    with torch.inference_mode(), policy._inference_convolutions():
        in_inference_mode = branch._embed(batch)
    assert next(branch.inference_encoder().f_v.parameters()).is_inference()
    torch.testing.assert_close(in_inference_mode, embeddings, atol=1e-6, rtol=0.0)


def test_finetuning_trains_the_tactile_tower_only(encoder_dir):
    torch.manual_seed(0)
    cfg = tiny_lvtg_config(
        tactile_mode="pretrained", tactile_encoder_path=str(encoder_dir), tactile_encoder_finetune=True
    )
    policy = ACTLVTGPolicy(cfg)
    branch = policy.model.tactile_branch
    encoder = branch.encoder
    before = copy.deepcopy(encoder.state_dict())
    batch = _with_raw_inputs(random_batch())
    policy.eval()
    tokens_before = branch(batch)[0].detach()
    optimizer = torch.optim.SGD([p for p in policy.parameters() if p.requires_grad], lr=1e-1)
    policy.train()
    assert not encoder.training  # batch-norm statistics stay fixed
    loss, _ = policy.forward(batch)
    loss.backward()
    optimizer.step()
    assert all(p.grad is not None for p in encoder.g_t.parameters())
    assert all(
        p.grad is None and not p.requires_grad for p in (*encoder.f_v.parameters(), *encoder.g_v.parameters())
    )
    after = encoder.state_dict()
    changed = {k for k in after if not torch.equal(after[k], before[k])}
    assert changed and all(k.startswith(("f_t.", "g_t.")) for k in changed)
    assert not any("running" in k for k in changed)
    # Evaluation uses the updated tower (the folded inference copy is rebuilt, not stale).
    policy.eval()
    t = encoder.encode_tactile({k: batch[k] for k in TACTILE_KEYS}, batch[OBS_STATE])
    tokens_after = branch(batch)[0]
    torch.testing.assert_close(tokens_after[0], branch.tactile_proj(t), atol=1e-5, rtol=1e-4)
    assert not torch.allclose(tokens_after[0], tokens_before[0])


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"tactile_mode": "raw"}, "needs `tactile_mode='pretrained'`"),
        ({"tactile_mode": "pretrained", "tactile_cache_features": True}, "cannot be cached"),
    ],
)
def test_finetuning_refuses_what_it_cannot_do(overrides, match):
    with pytest.raises(ValueError, match=match):
        tiny_lvtg_config(tactile_encoder_finetune=True, **overrides)
