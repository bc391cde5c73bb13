"""`act_lvtg` "pretrained" mode with `inference_int8_encoder`: the frozen encoder's trunks in int8 at
inference, quantised with activation ranges the policy records while it trains."""

import copy
import logging

import pytest
import torch
from act_lvtg_helpers import TACTILE_KEYS, random_batch, tiny_lvtg_config
from lerobot.utils.constants import OBS_STATE

from lerobot_lvtg.datasets.synthetic import FRONT_KEY
from lerobot_lvtg.encoder.configuration_lvtg_encoder import LVTGEncoderConfig
from lerobot_lvtg.encoder.int8_trunks import ActivationRanges, Int8Trunk
from lerobot_lvtg.encoder.modeling_lvtg_encoder import LVTGEncoder, ResNetTrunk
from lerobot_lvtg.policies.act_lvtg.modeling_act_lvtg import ACTLVTGPolicy
from lerobot_lvtg.policies.act_lvtg.steps_act_lvtg import raw_input_key


@pytest.fixture(scope="module")
def encoder_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("lvtg_encoder")
    torch.manual_seed(0)
    cfg = LVTGEncoderConfig(visual_key=FRONT_KEY, tactile_keys=TACTILE_KEYS, embed_dim=16)
    LVTGEncoder(cfg, load_backbone_weights=False).save_pretrained(path)
    return path


def _policy(encoder_dir, **overrides) -> ACTLVTGPolicy:
    torch.manual_seed(0)
    return ACTLVTGPolicy(
        tiny_lvtg_config(tactile_mode="pretrained", tactile_encoder_path=str(encoder_dir), **overrides)
    )


def _batch(seed: int = 0) -> dict:
    batch = random_batch(seed=seed)
    # What the preprocessor's `lvtg_keep_raw_inputs` step adds.
    return {**batch, raw_input_key(FRONT_KEY): batch[FRONT_KEY], raw_input_key(OBS_STATE): batch[OBS_STATE]}


@pytest.fixture(scope="module")
def trained(encoder_dir):
    """A policy with `inference_int8_encoder='all'` after two training forwards, and their batches."""
    policy = _policy(encoder_dir, inference_int8_encoder="all").train()
    batches = [_batch(0), _batch(1)]
    for batch in batches:
        policy.forward(batch)
    return policy, batches


def test_training_records_the_ranges_of_what_the_frozen_trunks_encode(encoder_dir, trained):
    policy, batches = trained
    branch = policy.model.tactile_branch
    assert set(branch.activation_ranges) == {"f_t", "f_v"}
    # Independent expectation: the saved encoder, loaded on its own, observed on the same normalised inputs.
    reference = LVTGEncoder.from_pretrained(encoder_dir).eval()
    expected = {"f_t": ActivationRanges(reference.f_t), "f_v": ActivationRanges(reference.f_v)}
    f_t, f_v = (expected[name].observing_trunk(getattr(reference, name)) for name in ("f_t", "f_v"))
    for batch in batches:
        f_t(torch.cat(reference._tactile_list({k: batch[k] for k in TACTILE_KEYS})))
        cfg = reference.config
        f_v(
            reference._prepare(
                batch[FRONT_KEY], cfg.visual_image_size, reference.visual_mean, reference.visual_std
            )
        )
    for name in ("f_t", "f_v"):
        torch.testing.assert_close(
            branch.activation_ranges[name].ranges, expected[name].ranges, atol=1e-4, rtol=1e-4
        )


def test_observing_while_training_leaves_the_embeddings_as_they_were(encoder_dir, trained):
    policy, batches = trained
    branch = policy.model.tactile_branch
    reference = LVTGEncoder.from_pretrained(encoder_dir).eval()
    batch = batches[0]
    assert branch.training
    embeddings = branch._embed(batch)
    t = reference.encode_tactile({k: batch[k] for k in TACTILE_KEYS}, batch[OBS_STATE])
    v = reference.encode_visual(batch[FRONT_KEY])
    torch.testing.assert_close(embeddings, torch.stack([t, v], dim=1), atol=1e-5, rtol=1e-4)


def test_checkpoints_keep_the_ranges_and_the_option(trained, tmp_path):
    policy, _ = trained
    policy.save_pretrained(tmp_path)
    loaded = ACTLVTGPolicy.from_pretrained(tmp_path)
    for name in ("f_t", "f_v"):
        torch.testing.assert_close(
            loaded.model.tactile_branch.activation_ranges[name].ranges,
            policy.model.tactile_branch.activation_ranges[name].ranges,
        )
    assert loaded.config.inference_int8_encoder == "all"
    assert loaded.model.tactile_branch.int8_trunks == ("f_t", "f_v")


@pytest.mark.parametrize(("option", "int8_names"), [("tactile", {"f_t"}), ("all", {"f_t", "f_v"})])
def test_eval_runs_the_named_trunks_in_int8_close_to_float(trained, option, int8_names):
    policy, batches = trained
    float_policy = copy.deepcopy(policy).eval()
    float_branch = float_policy.model.tactile_branch
    float_branch.int8_trunks = ()
    policy = copy.deepcopy(policy).eval()
    branch = policy.model.tactile_branch
    branch.int8_trunks = {"tactile": ("f_t",), "all": ("f_t", "f_v")}[option]
    batch = batches[1]
    # As `lerobot-eval` and `lvtg-sim-eval` call the policy.
    with torch.inference_mode(), policy._inference_convolutions():
        embeddings = branch._embed(batch)
    folded = branch.inference_encoder()
    assert {name for name in ("f_t", "f_v") if isinstance(getattr(folded, name), Int8Trunk)} == int8_names
    assert all(isinstance(getattr(folded, name), ResNetTrunk) for name in {"f_t", "f_v"} - int8_names)
    with torch.inference_mode():
        expected = float_branch._embed(batch)
    for i, name in enumerate(("f_t", "f_v")):  # embeddings are (t, v)
        cosine = torch.nn.functional.cosine_similarity(embeddings[:, i], expected[:, i])
        if name in int8_names:
            assert not torch.equal(embeddings[:, i], expected[:, i]) and cosine.min() > 0.95
        else:
            torch.testing.assert_close(embeddings[:, i], expected[:, i], atol=1e-5, rtol=1e-4)


def test_the_int8_copy_follows_loaded_ranges(trained):
    policy, batches = trained
    policy = copy.deepcopy(policy).eval()
    branch = policy.model.tactile_branch
    with torch.no_grad():
        before = branch._embed(batches[0])
    state = policy.state_dict()
    key = "model.tactile_branch.activation_ranges.f_t.ranges"
    state[key] = state[key] * 4.0  # coarser grids
    policy.load_state_dict(state)
    with torch.no_grad():
        after = branch._embed(batches[0])
    assert not torch.equal(after[:, 0], before[:, 0])


def test_without_recorded_ranges_the_encoder_stays_float_with_a_warning(encoder_dir, caplog):
    policy = _policy(encoder_dir, inference_int8_encoder="tactile").eval()  # never trained: no ranges
    reference = _policy(encoder_dir).eval()
    batch = _batch(0)
    with caplog.at_level(logging.WARNING), torch.no_grad():
        embeddings = policy.model.tactile_branch._embed(batch)
        expected = reference.model.tactile_branch._embed(batch)
    torch.testing.assert_close(embeddings, expected, atol=0.0, rtol=0.0)
    assert "`inference_int8_encoder`" in caplog.text and "no activation ranges" in caplog.text


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"tactile_mode": "raw"}, "only `tactile_mode='pretrained'` has"),
        ({"tactile_mode": "pretrained", "tactile_encoder_finetune": True}, "trains f_t"),
        (
            {"tactile_mode": "pretrained", "inference_int8_encoder": "int4"},
            "`inference_int8_encoder` must be",
        ),
    ],
)
def test_int8_encoder_refuses_what_it_cannot_do(overrides, match):
    overrides = {"inference_int8_encoder": "tactile", **overrides}
    with pytest.raises(ValueError, match=match):
        tiny_lvtg_config(**overrides)


def test_reset_in_eval_mode_builds_the_inference_copy_before_the_first_step(trained):
    """An episode's first `select_action` finds the (int8) copy ready: `reset()` built it, as LeRobot's
    evaluation and recording loops call it before each episode."""
    policy, _ = trained
    policy = copy.deepcopy(policy).eval()
    branch = policy.model.tactile_branch
    branch._folded = None
    policy.reset()
    assert branch._folded is not None and isinstance(branch._folded[0].f_t, Int8Trunk)
    built = branch._folded[0]
    policy.select_action({k: v[:1] for k, v in _batch(0).items() if k.startswith("observation.")})
    assert branch._folded[0] is built
    policy.train()
    branch._folded = None
    policy.reset()  # in training nothing is built
    assert branch._folded is None


def test_without_the_visual_embedding_all_quantises_f_t_alone(encoder_dir):
    policy = _policy(encoder_dir, inference_int8_encoder="all", tactile_use_visual_embedding=False).train()
    branch = policy.model.tactile_branch
    assert set(branch.activation_ranges) == {"f_t"} and branch.int8_trunks == ("f_t",)
    policy.forward(_batch(0))
    policy.eval()
    folded = branch.inference_encoder()
    assert isinstance(folded.f_t, Int8Trunk) and isinstance(folded.f_v, ResNetTrunk)
