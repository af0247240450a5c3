"""Attention maps: normalisation, a known attention pattern, the PNG grid, foreign checkpoints."""

import numpy as np
import pytest
import timm
import torch
from PIL import Image

from eval.attention import attention_maps, encoder_heatmaps, minmax, overlay, save_grid, upsample
from stp.encoder import Encoder
from stp.formats.random_init import random_encoder
from stp.cli import main
from stp.models.vit import VisionTransformer


def test_each_head_sums_to_one_before_and_after_dropping_cls():
    encoder = random_encoder("vit_tiny_patch16", image_size=32, seed=0)
    images = torch.randn(2, 3, 32, 32)
    encoder.backbone.set_attention_capture(True)
    encoder(images)
    raw = encoder.backbone.blocks[-1].attn.attention_weights
    encoder.backbone.set_attention_capture(False)
    assert torch.allclose(raw[:, :, 0, :].sum(-1), torch.ones(2, 3), atol=1e-5)  # CLS row over all keys
    maps = attention_maps(encoder, images)
    assert maps.shape == (2, 3, 2, 2)
    assert torch.allclose(maps.sum(dim=(-2, -1)), torch.ones(2, 3), atol=1e-5)  # renormalised over patches
    expected = raw[:, :, 0, 1:] / raw[:, :, 0, 1:].sum(-1, keepdim=True)
    assert torch.allclose(maps.flatten(2), expected, atol=1e-6)
    assert all(block.attn.attention_weights is None for block in encoder.backbone.blocks)  # capture is off again


def test_known_attention_pattern_lights_up_that_patch():
    """Weights set so the CLS query matches one patch's key: the overlay is hottest on that patch."""
    vit = VisionTransformer(img_size=64, patch_size=16, embed_dim=32, depth=1, num_heads=1)
    target = 6  # row 1, column 2 of the 4x4 grid
    with torch.no_grad():
        vit.patch_embed.proj.weight.zero_()
        vit.patch_embed.proj.bias.zero_()
        vit.cls_token.copy_(vit.pos_embed[:, 1 + target] - vit.pos_embed[:, 0])
        attn = vit.blocks[0].attn
        eye = torch.eye(32)
        attn.qkv.weight.copy_(torch.cat([eye, 20.0 * eye, eye]))
        attn.qkv.bias.zero_()
        vit.blocks[0].norm1.weight.fill_(1.0)
        vit.blocks[0].norm1.bias.zero_()
    encoder = Encoder(vit, 64)
    frames = np.random.default_rng(0).integers(0, 255, (1, 64, 64, 3), dtype=np.uint8)
    maps, heat = encoder_heatmaps(encoder, frames)
    assert int(np.argmax(maps[0])) == target and maps[0].flatten()[target] > 0.9
    row, col = divmod(target, 4)
    y, x = np.unravel_index(np.argmax(heat[0]), heat[0].shape)
    assert row * 16 <= y < (row + 1) * 16 and col * 16 <= x < (col + 1) * 16
    overlaid = overlay(frames[0], heat[0], alpha=1.0)
    centre = overlaid[row * 16 + 8, col * 16 + 8]
    far = overlaid[56, 8]
    assert centre.astype(int).sum() > 500 and far.astype(int).sum() < 60  # inferno: bright yellow high, near-black low


def test_minmax_and_upsample():
    maps = torch.tensor([[[1.0, 2.0], [3.0, 5.0]]])
    norm = minmax(maps)
    assert norm.min() == 0 and norm.max() == 1
    up = upsample(norm, (8, 8), "bilinear")
    assert up.shape == (1, 8, 8) and up.min() >= 0 and up.max() <= 1
    with pytest.raises(ValueError, match="bilinear or bicubic"):
        upsample(norm, (8, 8), "nearest")


def test_grid_png_size(tmp_path):
    rows = [(f"enc{r}", [np.zeros((32, 32, 3), np.uint8)] * 3) for r in range(2)]
    save_grid(rows, ["a", "b", "c"], tmp_path / "grid.png", title="[CLS] attention, block 12 of 12")
    width, height = Image.open(tmp_path / "grid.png").size  # 2.2 in per image, a colour bar, the title; 110 dpi
    assert (width, height) == (round((2.2 * 3 + 0.9) * 110), round((2.2 * 2 + 0.4) * 110))


def test_cli_with_foreign_checkpoints(tmp_path):
    from stp.models import create_model

    torch.manual_seed(0)
    mae = create_model("mae_vit_tiny_patch16", img_size=32, depth=2, decoder_depth=1)
    torch.save({"model": mae.state_dict()}, tmp_path / "mae.pth")
    ref = timm.models.vision_transformer.VisionTransformer(img_size=32, patch_size=16, embed_dim=192, depth=1, num_heads=3)
    torch.save(ref.state_dict(), tmp_path / "timm.pth")
    images = []
    for k in range(3):
        path = tmp_path / f"im{k}.png"
        Image.fromarray(np.random.default_rng(k).integers(0, 255, (48, 48, 3), dtype=np.uint8)).save(path)
        images.append(str(path))
    out = tmp_path / "out"
    code = main(["attention", "--encoder", str(tmp_path / "mae.pth"), "--encoder", str(tmp_path / "timm.pth"),
                 "--encoder", "random:vit_tiny_patch16", "--encoder-image-size", "32", "--labels", "MAE", "timm", "random",
                 "--images", *images, "--out", str(out)])
    assert code == 0
    raw = np.load(out / "attention_maps.npz")
    assert raw["MAE"].shape == (3, 2, 2) and raw["timm"].shape == (3, 2, 2)
    assert np.allclose(raw["random"].sum(axis=(1, 2)), 1.0, atol=1e-5)
    width, height = Image.open(out / "attention.png").size
    assert (width, height) == (round((2.2 * 3 + 0.9) * 110), round((2.2 * 4 + 0.4) * 110))  # + colour bar, title
