"""Project checkpoints and foreign ones (released STP .pth, MAE .pth, timm state dicts) through load_encoder."""

import argparse
import json

import numpy as np
import pytest
import timm
import torch
from safetensors.torch import save_file

from stp import load_encoder
from stp.checkpoint import CheckpointError, load_model, save_checkpoint
from stp.formats.random_init import random_encoder
from stp.models import create_model


@pytest.fixture(scope="module")
def tiny_stp():
    torch.manual_seed(0)
    return create_model("stp_vit_tiny_patch16", img_size=32, depth=2, decoder_depth=1).eval()


def features(model, x):
    with torch.no_grad():
        return model.forward_encoder(x)[0][:, 0]


def test_project_checkpoint_roundtrip(tmp_path, tiny_stp):
    path = save_checkpoint(tmp_path / "ckpt", tiny_stp, objective="stp", step=7, extra={"note": "x"})
    assert sorted(p.name for p in path.iterdir()) == ["config.json", "model.safetensors"]
    config = json.loads((path / "config.json").read_text())
    assert config["step"] == 7 and config["objective"] == "stp" and config["image_size"] == 32
    model, config2 = load_model(path)
    assert config2 == {k: v for k, v in config.items() if k != "sha256"}  # the file's metadata cannot hold its own checksum
    assert set(config["sha256"]) == {"model.safetensors"}
    for (k, a), (k2, b) in zip(sorted(tiny_stp.state_dict().items()), sorted(model.state_dict().items())):
        assert k == k2 and torch.equal(a, b)
    encoder = load_encoder(path)
    assert not encoder.training and not any(p.requires_grad for p in encoder.parameters())
    x = torch.randn(2, 3, 32, 32)
    assert torch.allclose(encoder(x), features(tiny_stp, x), atol=1e-6)
    assert encoder.embed_dim == 192 and encoder.image_size == 32
    # Overwriting is atomic and leaves no temp folders behind.
    save_checkpoint(path, tiny_stp, objective="stp", step=8)
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt"]
    assert json.loads((path / "config.json").read_text())["step"] == 8


def test_released_stp_pth_layout(tmp_path, tiny_stp):
    path = tmp_path / "stp_released.pth"
    torch.save({"model": tiny_stp.state_dict(), "args": argparse.Namespace(lr=1.0), "epoch": 49,
                "optimizer": {}, "scaler": {}}, path)
    encoder = load_encoder(path)
    x = torch.randn(2, 3, 32, 32)
    assert torch.allclose(encoder(x), features(tiny_stp, x), atol=1e-6)


def test_mae_pth_encoder_only_and_with_decoder(tmp_path):
    torch.manual_seed(1)
    mae = create_model("mae_vit_tiny_patch16", img_size=32, depth=2, decoder_depth=1).eval()
    full, encoder_only = tmp_path / "mae_full.pth", tmp_path / "mae_encoder.pth"
    torch.save({"model": mae.state_dict()}, full)
    torch.save({"model": {k: v for k, v in mae.state_dict().items() if not k.startswith(("decoder", "mask_token"))}}, encoder_only)
    x = torch.randn(2, 3, 32, 32)
    for path in [full, encoder_only]:
        assert torch.allclose(load_encoder(path)(x), features(mae, x), atol=1e-6)


def test_timm_state_dicts_pth_and_safetensors(tmp_path):
    torch.manual_seed(2)
    ref = timm.models.vision_transformer.VisionTransformer(
        img_size=48, patch_size=16, embed_dim=384, depth=1, num_heads=6, num_classes=10, global_pool="token"
    ).eval()
    torch.save(ref.state_dict(), tmp_path / "timm.pth")
    save_file({k: v.contiguous() for k, v in ref.state_dict().items()}, tmp_path / "timm.safetensors")
    x = torch.randn(2, 3, 48, 48)
    with torch.no_grad():
        expected = ref.forward_head(ref.forward_features(x), pre_logits=True)
    for name in ["timm.pth", "timm.safetensors"]:
        encoder = load_encoder(tmp_path / name)
        assert encoder.backbone.num_heads == 6 and encoder.image_size == 48
        assert torch.allclose(encoder(x), expected, atol=1e-5)


def test_image_size_change_regenerates_sincos(tmp_path, tiny_stp):
    path = save_checkpoint(tmp_path / "c", tiny_stp, objective="stp")
    encoder = load_encoder(path, image_size=64)
    assert encoder.image_size == 64 and encoder.backbone.pos_embed.shape == (1, 17, 192)
    reference = create_model("vit_tiny_patch16", img_size=64, depth=2)
    assert torch.allclose(encoder.backbone.pos_embed, reference.pos_embed, atol=1e-6)


def test_preprocess_uint8_frames(tiny_stp, tmp_path):
    encoder = load_encoder(save_checkpoint(tmp_path / "c", tiny_stp, objective="stp"))
    frames = np.full((2, 64, 64, 3), 255, dtype=np.uint8)
    x = encoder.preprocess(frames)
    assert x.shape == (2, 3, 32, 32)
    expected = (1.0 - torch.tensor(encoder.mean)) / torch.tensor(encoder.std)
    assert torch.allclose(x[0, :, 5, 5], expected, atol=1e-5)
    assert encoder(x).shape == (2, 192)
    with pytest.raises(ValueError, match=r"expected uint8 frames \(B, H, W, 3\)"):
        encoder.preprocess(np.zeros((2, 3, 32, 32), dtype=np.uint8))


def test_bad_checkpoints_name_the_problem(tmp_path, tiny_stp):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_encoder(tmp_path / "nope.pth")
    good = tmp_path / "good.pth"
    torch.save({"model": tiny_stp.state_dict()}, good)
    truncated = tmp_path / "truncated.pth"
    truncated.write_bytes(good.read_bytes()[:5000])
    with pytest.raises(CheckpointError, match="truncated or corrupt"):
        load_encoder(truncated)
    path = save_checkpoint(tmp_path / "c", tiny_stp, objective="stp")
    data = (path / "model.safetensors").read_bytes()
    (path / "model.safetensors").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="checksum mismatch"):  # config.json's checksum
        load_encoder(path)
    (tmp_path / "loose.safetensors").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="truncated or corrupt"):
        load_encoder(tmp_path / "loose.safetensors")
    resnet = {"conv1.weight": torch.zeros(64, 3, 7, 7), "fc.weight": torch.zeros(10, 512)}
    torch.save(resnet, tmp_path / "resnet.pth")
    with pytest.raises(CheckpointError, match="not a ViT encoder.*conv1.weight"):
        load_encoder(tmp_path / "resnet.pth")
    state = dict(tiny_stp.state_dict())
    del state["blocks.1.mlp.fc2.bias"]
    torch.save(state, tmp_path / "missing.pth")
    with pytest.raises(CheckpointError, match=r"missing \['blocks.1.mlp.fc2.bias'\]"):
        load_encoder(tmp_path / "missing.pth")


def test_random_encoder_is_seeded():
    a, b, c = random_encoder("vit_tiny_patch16", 32, seed=0), random_encoder("vit_tiny_patch16", 32, seed=0), random_encoder("vit_tiny_patch16", 32, seed=1)
    assert a.fingerprint == b.fingerprint != c.fingerprint
    assert load_encoder("random:vit_tiny_patch16", image_size=32).fingerprint == a.fingerprint
    with pytest.raises(CheckpointError):
        random_encoder("stp_vit_tiny_patch16")
