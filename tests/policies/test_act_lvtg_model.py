"""`act_lvtg` model: parity with LeRobot's ACT, the raw tactile branch, diagnostics, config errors."""

import copy

import pytest
import torch
import torchvision
from act_lvtg_helpers import (
    TACTILE_KEYS,
    policy_features,
    random_batch,
    tiny_act_config,
    tiny_lvtg_config,
)
from lerobot.policies.act.modeling_act import ACTPolicy
from lerobot.utils.constants import ACTION
from torchvision.models._utils import IntermediateLayerGetter
from torchvision.ops.misc import FrozenBatchNorm2d

from lerobot_lvtg.datasets.synthetic import FRONT_KEY, TACTILE_LEFT_KEY, TACTILE_RIGHT_KEY
from lerobot_lvtg.encoder.modeling_lvtg_encoder import ResNetTrunk
from lerobot_lvtg.policies.act_lvtg.bfloat16_trunks import bfloat16_trunks, run_in_bfloat16
from lerobot_lvtg.policies.act_lvtg.modeling_act_lvtg import ACTLVTGPolicy


def _both(seed=0):
    torch.manual_seed(seed)
    # LeRobot's ACT keeps PyTorch's weight layout and oneDNN's kernels at inference: so does ours here, for
    # bitwise parity.
    ours = ACTLVTGPolicy(
        tiny_lvtg_config(
            tactile_mode="none", inference_channels_last=False, inference_native_convolutions=False
        )
    )
    torch.manual_seed(seed)
    ref = ACTPolicy(tiny_act_config(policy_features(drop=tuple(TACTILE_KEYS))))
    return ours, ref


def test_none_mode_is_lerobot_act():
    ours, ref = _both()
    # Same seed, same parameters: the tactile keys neither build modules nor consume random numbers.
    ours_sd, ref_sd = ours.state_dict(), ref.state_dict()
    assert ours_sd.keys() == ref_sd.keys()
    for key in ref_sd:
        assert torch.equal(ours_sd[key], ref_sd[key]), key
    batch = random_batch()
    ours.eval(), ref.eval()
    assert torch.equal(ours.predict_action_chunk(batch), ref.predict_action_chunk(batch))
    # Training loss (VAE sampling and dropout drawn from the same seed) is the same number.
    ours.train(), ref.train()
    torch.manual_seed(1)
    loss_ours, parts_ours = ours.forward(batch)
    torch.manual_seed(1)
    loss_ref, parts_ref = ref.forward(batch)
    assert torch.equal(loss_ours, loss_ref) and parts_ours == parts_ref


def test_none_mode_loads_act_weights_strictly():
    ours, _ = _both(seed=0)
    _, ref = _both(seed=5)
    ours.load_state_dict(ref.state_dict(), strict=True)
    batch = random_batch(seed=3)
    ours.eval(), ref.eval()
    assert torch.equal(ours.select_action(batch), ref.select_action(batch))


def test_image_features_exclude_tactile():
    cfg = tiny_lvtg_config(tactile_mode="raw")
    assert list(cfg.image_features) == [FRONT_KEY]
    assert list(cfg.tactile_features) == [TACTILE_LEFT_KEY, TACTILE_RIGHT_KEY]


@pytest.fixture(scope="module")
def raw_policy():
    """A raw-mode policy for the tests below (ResNet construction is the slow part); copy it to modify it."""
    torch.manual_seed(0)
    return ACTLVTGPolicy(tiny_lvtg_config(tactile_mode="raw"))


@pytest.mark.parametrize(
    ("tokens", "shared"), [("pooled", True), ("feature_map", False)], ids=["pooled-shared", "fmap-per_finger"]
)
def test_raw_mode_adds_tactile_tokens_that_matter(tokens, shared):
    torch.manual_seed(0)
    policy = ACTLVTGPolicy(
        tiny_lvtg_config(tactile_mode="raw", tactile_tokens=tokens, tactile_shared_backbone=shared)
    )
    batch = random_batch()
    # Count the encoder's sequence with a hook: ACT's tokens (latent, state, 2x2 RGB cells) plus ours.
    seen = {}
    policy.model.encoder.register_forward_hook(lambda m, a, out: seen.update(S=out.shape[0]))
    policy.eval()
    chunk = policy.predict_action_chunk(batch)
    # 48x64 tactile -> 2x2 layer-4 cells per finger; pooled -> one token per finger.
    per_finger = 4 if tokens == "feature_map" else 1
    assert seen["S"] == 1 + 1 + 4 + 2 * per_finger
    assert chunk.shape == (3, 5, 7)
    # Changing only the touch changes the actions; gradients reach the tactile backbone.
    other = dict(batch, **{TACTILE_LEFT_KEY: torch.rand_like(batch[TACTILE_LEFT_KEY])})
    assert not torch.allclose(policy.predict_action_chunk(other), chunk)
    policy.train()
    loss, _ = policy.forward(batch)
    loss.backward()
    grads = [p.grad for p in policy.model.tactile_branch.backbones.parameters() if p.requires_grad]
    assert any(g is not None and g.abs().sum() > 0 for g in grads)


def test_tactile_streams_of_different_sizes():
    features = policy_features()
    from lerobot.configs.types import PolicyFeature

    features[TACTILE_RIGHT_KEY] = PolicyFeature(type=features[TACTILE_RIGHT_KEY].type, shape=(3, 96, 80))
    policy = ACTLVTGPolicy(tiny_lvtg_config(features, tactile_mode="raw", tactile_tokens="feature_map"))
    batch = random_batch()
    batch[TACTILE_RIGHT_KEY] = torch.rand(3, 3, 96, 80)
    policy.eval()
    assert policy.predict_action_chunk(batch).shape == (3, 5, 7)


def test_raw_input_norm_uses_the_streams_own_statistics(raw_policy):
    policy = copy.deepcopy(raw_policy)
    policy.train()
    batches = [random_batch(seed=s) for s in range(3)]
    for b in batches:
        b[TACTILE_LEFT_KEY] = b[TACTILE_LEFT_KEY] * 0.2 + 0.1  # a dark gel, nothing like ImageNet
        policy.forward(b)
    norm = policy.model.tactile_branch.input_norm[0]
    pixels = torch.cat([b[TACTILE_LEFT_KEY] for b in batches]).transpose(0, 1).reshape(3, -1).double()
    torch.testing.assert_close(norm.mean, pixels.mean(1))
    torch.testing.assert_close((norm.m2 / (norm.count - 1)).sqrt(), pixels.std(1))


def test_diagnostics_zero_and_shuffle(raw_policy):
    policy = copy.deepcopy(raw_policy)
    cfg = policy.config
    policy.eval()
    batch = random_batch(batch_size=4)
    normal = policy.predict_action_chunk(batch)
    cfg.tactile_diagnostic = "zero"
    zeroed = policy.predict_action_chunk(batch)
    # Zeroing touch = feeding zero tactile tokens: independent of the tactile images.
    other = dict(batch, **{k: torch.rand_like(batch[k]) for k in TACTILE_KEYS})
    assert torch.equal(policy.predict_action_chunk(other), zeroed)
    assert not torch.allclose(zeroed, normal)
    cfg.tactile_diagnostic = "shuffle"
    torch.manual_seed(3)
    shift = int(torch.randint(1, 4, (1,)))
    torch.manual_seed(3)
    shuffled = policy.predict_action_chunk(batch)
    # Shuffling = each sample gets another sample's touch: same as rolling the tactile images.
    cfg.tactile_diagnostic = "none"
    rolled = dict(batch, **{k: batch[k].roll(shift, dims=0) for k in TACTILE_KEYS})
    torch.testing.assert_close(shuffled, policy.predict_action_chunk(rolled))
    # Training is never ablated (a copy, since a training step updates the input statistics).
    twin = copy.deepcopy(policy)
    policy.train(), twin.train()
    cfg.tactile_diagnostic = "zero"
    torch.manual_seed(4)
    loss_a, _ = policy.forward(batch)
    twin.config.tactile_diagnostic = "none"
    torch.manual_seed(4)
    loss_b, _ = twin.forward(batch)
    assert torch.equal(loss_a, loss_b)


def test_vector_tactile_key_is_rejected_naming_it():
    from lerobot.configs import FeatureType
    from lerobot.configs.types import PolicyFeature

    features = policy_features()
    features["observation.images.tactile_force"] = PolicyFeature(type=FeatureType.STATE, shape=(6,))
    with pytest.raises(ValueError, match="observation.images.tactile_force"):
        ACTLVTGPolicy(tiny_lvtg_config(features, tactile_mode="raw"))
    features = policy_features()
    features["observation.tactile"] = PolicyFeature(type=FeatureType.STATE, shape=(16,))
    with pytest.raises(ValueError, match=r"'observation.tactile'.*3-channel image"):
        ACTLVTGPolicy(tiny_lvtg_config(features, tactile_mode="raw", tactile_keys=["observation.tactile"]))


def test_missing_tactile_keys_are_errors_naming_them():
    no_touch = policy_features(drop=tuple(TACTILE_KEYS))
    with pytest.raises(ValueError, match="observation.images.tactile"):
        ACTLVTGPolicy(tiny_lvtg_config(no_touch, tactile_mode="raw"))
    with pytest.raises(ValueError, match="'observation.images.tactile_middle'.*absent from the dataset"):
        ACTLVTGPolicy(
            tiny_lvtg_config(
                tactile_mode="raw", tactile_keys=[TACTILE_LEFT_KEY, "observation.images.tactile_middle"]
            )
        )


def test_config_errors_name_the_field():
    from lerobot_lvtg.policies.act_lvtg.configuration_act_lvtg import ACTLVTGConfig

    with pytest.raises(ValueError, match="tactile_encoder_path"):
        ACTLVTGPolicy(tiny_lvtg_config(tactile_mode="pretrained"))
    with pytest.raises(ValueError, match="tactile_mode"):
        ACTLVTGConfig(tactile_mode="touchy", device="cpu")
    with pytest.raises(ValueError, match="observation.images.front.*input_image_size"):
        ACTLVTGPolicy(tiny_lvtg_config(input_image_size=[480, 640]))


def test_action_keys_untouched(raw_policy):
    # The batch keeps ACT's own contract: actions in, (B, chunk, action_dim) out.
    policy = copy.deepcopy(raw_policy)
    batch = random_batch()
    loss, parts = policy.forward(batch)
    assert set(parts) == {"l1_loss", "kld_loss"} and batch[ACTION].shape == (3, 5, 7)


def test_raw_fingers_share_one_backbone_pass_in_eval_mode_with_the_same_tokens():
    """Eval mode batches the two fingers through the shared backbone; the tokens equal per-finger passes."""
    from lerobot_lvtg.policies.act_lvtg.modeling_act_lvtg import ACTLVTG

    torch.manual_seed(0)
    model = ACTLVTG(tiny_lvtg_config(tactile_mode="raw"))
    branch = model.tactile_branch
    branch.train()
    batch = random_batch(batch_size=3)
    branch(batch)  # accumulates input statistics and batch-norm running statistics
    branch.eval()
    tokens, _, _ = branch(batch)
    xs = [branch.input_norm[i](batch[k]) for i, k in enumerate(branch.keys)]
    separate = [branch.backbones[0](x)["feature_map"] for x in xs]
    expected = torch.cat([branch.proj(f.mean(dim=(2, 3), keepdim=True)).flatten(1)[None] for f in separate])
    torch.testing.assert_close(tokens, expected, atol=1e-5, rtol=1e-5)


def test_cpu_inference_holds_the_convolutions_channels_last_with_the_same_actions(tmp_path):
    """Eval mode on CPU: every convolution weight channels-last, the actions those of the default layout
    (float rounding apart); a checkpoint saved in eval mode reloads the same weights; training restores
    PyTorch's layout."""
    torch.manual_seed(0)
    policy = ACTLVTGPolicy(tiny_lvtg_config(tactile_mode="raw"))
    reference = copy.deepcopy(policy)
    reference.config.inference_channels_last = False
    convs = [
        m.weight for m in policy.model.modules() if isinstance(m, torch.nn.Conv2d) and m.kernel_size != (1, 1)
    ]
    batch = random_batch()
    policy.eval(), reference.eval()
    assert convs and all(
        w.is_contiguous(memory_format=torch.channels_last) and not w.is_contiguous() for w in convs
    )
    assert all(m.weight.is_contiguous() for m in reference.model.modules() if isinstance(m, torch.nn.Conv2d))
    torch.testing.assert_close(
        policy.predict_action_chunk(batch), reference.predict_action_chunk(batch), atol=1e-5, rtol=1e-5
    )
    policy.save_pretrained(tmp_path)
    loaded = ACTLVTGPolicy.from_pretrained(tmp_path)
    saved = policy.state_dict()
    assert all(torch.equal(v, saved[k]) for k, v in loaded.state_dict().items())
    policy.train()
    assert all(w.is_contiguous() for w in convs)


def test_cpu_inference_runs_native_convolutions_with_the_same_actions():
    """While an eval-mode policy predicts on CPU, oneDNN is off (seen from inside a convolution's forward),
    the actions equal those with oneDNN (float rounding apart), and the caller's setting is restored;
    training keeps oneDNN."""
    torch.manual_seed(0)
    policy = ACTLVTGPolicy(tiny_lvtg_config(tactile_mode="raw"))
    reference = copy.deepcopy(policy)
    reference.config.inference_native_convolutions = False
    seen = []
    conv = next(m for m in policy.model.tactile_branch.modules() if isinstance(m, torch.nn.Conv2d))
    conv.register_forward_pre_hook(lambda module, args: seen.append(torch.backends.mkldnn.enabled))
    batch = random_batch()
    policy.eval(), reference.eval()
    assert torch.backends.mkldnn.enabled
    actions = policy.predict_action_chunk(batch)
    assert seen == [False] and torch.backends.mkldnn.enabled
    torch.testing.assert_close(actions, reference.predict_action_chunk(batch), atol=1e-5, rtol=1e-5)
    policy.reset()
    policy.select_action({k: v[:1] for k, v in batch.items()})
    assert seen == [False, False] and torch.backends.mkldnn.enabled
    policy.train()
    policy.forward(batch)  # in training each finger is its own pass
    assert seen[:2] == [False, False] and len(seen) > 2 and all(seen[2:])
    # A caller that switched oneDNN off itself finds it off afterwards.
    policy.eval()
    with torch.backends.mkldnn.flags(enabled=False):
        policy.predict_action_chunk(batch)
        assert not torch.backends.mkldnn.enabled
    assert torch.backends.mkldnn.enabled


def test_a_bfloat16_trunk_changes_only_inside_the_context():
    """`run_in_bfloat16` keeps a trunk's parameters and state-dict keys; outside `bfloat16_trunks()` it
    computes exactly as before, inside it returns float32 features within bfloat16 rounding of them (8
    significant bits), from a copy with bfloat16 weights that is rebuilt once the weights change; for
    LeRobot's layer getter (`forward`) and the encoder's trunk (`feature_map`)."""
    torch.manual_seed(0)
    resnet = torchvision.models.resnet18(norm_layer=FrozenBatchNorm2d)
    getter = IntermediateLayerGetter(resnet, return_layers={"layer4": "feature_map"}).eval()
    trunk = ResNetTrunk(torchvision.models.resnet18()).eval()
    x = torch.rand(2, 3, 48, 64)
    with torch.no_grad():
        for module, call in ((getter, lambda m: m(x)["feature_map"]), (trunk, lambda m: m.feature_map(x))):
            plain = copy.deepcopy(module)
            keys = module.state_dict().keys()
            assert run_in_bfloat16(module) is module and module.state_dict().keys() == keys
            exact = call(plain)
            assert torch.equal(call(module), exact)
            with bfloat16_trunks():
                switched = call(module)
            assert switched.dtype == torch.float32 and not torch.equal(switched, exact)
            assert (switched - exact).abs().max() < 0.03 * exact.abs().max()
            fast = module.__dict__["_bfloat16_inference_copy"][0]
            assert type(fast) is type(plain) and next(fast.parameters()).dtype == torch.bfloat16
            assert module.state_dict().keys() == keys  # the copy is not a submodule
            # New weights: the copy follows them.
            module.conv1.weight.mul_(0.5)
            plain.conv1.weight.mul_(0.5)
            with bfloat16_trunks():
                rescaled = call(module)
            exact = call(plain)
            assert (rescaled - exact).abs().max() < 0.03 * exact.abs().max()


def test_cpu_inference_runs_the_trunks_in_bfloat16_when_asked(monkeypatch, caplog):
    """`inference_bfloat16_trunks`: in CPU eval mode the trunks run as bfloat16 copies (seen from a hook on
    their first convolution, which the copy carries) and the transformer is given float32, the actions stay close to the
    float32 ones; training is float32 throughout, and a CPU without bfloat16 dot products keeps float32
    (with a warning)."""
    torch.manual_seed(0)
    policy = ACTLVTGPolicy(tiny_lvtg_config(tactile_mode="raw", inference_bfloat16_trunks=True))
    reference = copy.deepcopy(policy)
    reference.config.inference_bfloat16_trunks = False
    seen = {"backbone": [], "tactile": [], "transformer": []}
    # What the trunks' first convolutions compute in, and what the transformer encoder is given.
    policy.model.backbone.conv1.register_forward_hook(lambda m, a, out: seen["backbone"].append(out.dtype))
    policy.model.tactile_branch.backbones[0].conv1.register_forward_hook(
        lambda m, a, out: seen["tactile"].append(out.dtype)
    )
    policy.model.encoder.register_forward_pre_hook(lambda m, a: seen["transformer"].append(a[0].dtype))
    batch = random_batch()
    monkeypatch.setattr("lerobot_lvtg.policies.act_lvtg.modeling_act_lvtg.bfloat16_supported", lambda: True)
    policy.eval(), reference.eval()
    actions = policy.predict_action_chunk(batch)
    assert seen == {"backbone": [torch.bfloat16], "tactile": [torch.bfloat16], "transformer": [torch.float32]}
    expected = reference.predict_action_chunk(batch)
    assert not torch.equal(actions, expected)
    torch.testing.assert_close(actions, expected, atol=0.05, rtol=0.0)
    policy.train(), reference.train()
    torch.manual_seed(1)
    loss, _ = policy.forward(batch)
    torch.manual_seed(1)
    assert torch.equal(loss, reference.forward(batch)[0])
    assert seen["backbone"][1:] == [torch.float32] and set(seen["tactile"][1:]) == {torch.float32}
    monkeypatch.setattr("lerobot_lvtg.policies.act_lvtg.modeling_act_lvtg.bfloat16_supported", lambda: False)
    del policy._bfloat16_usable
    policy.eval(), reference.eval()
    with caplog.at_level("WARNING"):
        assert torch.equal(policy.predict_action_chunk(batch), reference.predict_action_chunk(batch))
    assert "no bfloat16 dot-product instructions" in caplog.text
