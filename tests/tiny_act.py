"""The smallest ACT that trains and runs in a test: one size shared by the policy and deployment tests."""

TINY_CHUNK = 5
TINY_ACT = {
    "device": "cpu",
    "push_to_hub": False,
    "pretrained_backbone_weights": None,
    "dim_model": 32,
    "n_heads": 2,
    "dim_feedforward": 64,
    "n_encoder_layers": 1,
    "n_decoder_layers": 1,
    "n_vae_encoder_layers": 1,
    "latent_dim": 8,
    "chunk_size": TINY_CHUNK,
    "n_action_steps": TINY_CHUNK,
}
