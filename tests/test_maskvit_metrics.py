"""maskvit.metrics: Fréchet distance, FVD plumbing, LPIPS from a user-supplied backbone, and `predict`'s records."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from maskvit.metrics import (
    MIN_I3D_FRAMES, feature_stats, frechet_distance, fvd, i3d_features, load_i3d, load_lpips, lpips_distance,
)


# --------------------------------------------------------------------------------------------
# Fréchet distance
# --------------------------------------------------------------------------------------------
def test_frechet_distance_of_identical_feature_sets_is_zero():
    feats = np.random.default_rng(0).normal(size=(300, 16))
    stats = feature_stats(feats)
    assert abs(frechet_distance(*stats, *stats)) < 1e-8


def test_frechet_distance_matches_closed_form():
    """S2 = c^2 S1 -> sqrt(S1 S2) = c S1, so FD = |mu1 - mu2|^2 + (1 - c)^2 Tr S1 (S1 not diagonal)."""
    rng = np.random.default_rng(1)
    a = rng.normal(size=(5, 5))
    s1 = a @ a.T + 0.5 * np.eye(5)
    mu1, mu2, c = rng.normal(size=5), rng.normal(size=5), 2.5
    expected = np.square(mu1 - mu2).sum() + (1 - c) ** 2 * np.trace(s1)
    assert frechet_distance(mu1, s1, mu2, c**2 * s1) == pytest.approx(expected, rel=1e-9)
    # 1-D: (m1 - m2)^2 + (sd1 - sd2)^2
    assert frechet_distance(np.array([1.0]), np.array([[4.0]]), np.array([-2.0]), np.array([[9.0]])) == pytest.approx(9 + 1)


def test_frechet_distance_is_symmetric_for_non_commuting_covariances():
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(6, 6)), rng.normal(size=(6, 6))
    s1, s2 = a @ a.T + np.eye(6), b @ b.T + np.eye(6)
    mu1, mu2 = rng.normal(size=6), rng.normal(size=6)
    assert not np.allclose(s1 @ s2, s2 @ s1)
    d12, d21 = frechet_distance(mu1, s1, mu2, s2), frechet_distance(mu2, s2, mu1, s1)
    assert d12 > 0 and d12 == pytest.approx(d21, rel=1e-8)


# --------------------------------------------------------------------------------------------
# FVD plumbing
# --------------------------------------------------------------------------------------------
class StandInI3D(torch.nn.Module):
    """A stand-in for the I3D TorchScript weights, which cannot be downloaded here: the same call
    signature, and it fails like I3D on clips shorter than MIN_I3D_FRAMES or outside [-1, 1]."""

    def __init__(self):
        super().__init__()
        self.proj = torch.nn.Linear(6, 4)

    def forward(self, x: torch.Tensor, rescale: bool = False, resize: bool = False, return_features: bool = False) -> torch.Tensor:
        if x.shape[2] < 10:
            raise RuntimeError("clip too short for the temporal pooling")
        if bool(x.min() < -1.0) or bool(x.max() > 1.0):
            raise RuntimeError("input outside [-1, 1]")
        return self.proj(torch.cat([x.mean(dim=(2, 3, 4)), x.std(dim=(2, 3, 4))], dim=1))


@pytest.fixture
def i3d_file(tmp_path: Path) -> Path:
    torch.manual_seed(0)
    path = tmp_path / "i3d_torchscript.pt"
    torch.jit.script(StandInI3D()).save(str(path))
    return path


def test_fvd_from_a_torchscript_detector(i3d_file):
    rng = np.random.default_rng(0)
    real = rng.integers(0, 256, size=(12, 3, 8, 8, 3), dtype=np.uint8)  # 3 frames: padded to MIN_I3D_FRAMES
    other = np.clip(real.astype(int) // 2 + 100, 0, 255).astype(np.uint8)
    detector = load_i3d(i3d_file)
    real_features = i3d_features(real, detector, batch_size=5)
    assert real_features.shape == (12, 4) and real_features.dtype == np.float64
    same = fvd(i3d_features(real, detector), real_features)
    assert abs(same["value"]) < 1e-6 and same["num_videos"] == 12 and "under 256" in same["warning"]
    assert fvd(i3d_features(other, detector), real_features)["value"] > 0.1


def test_i3d_padding_repeats_first_and_last_frames():
    """A 3-frame clip is seen as [f0 x3, f0, f1, f2, f2 x4] (MIN_I3D_FRAMES = 10), in [-1, 1], as (N, 3, T, H, W)."""
    seen = []

    def detector(x, rescale, resize, return_features):
        assert (rescale, resize, return_features) == (False, True, True)
        seen.append(x)
        return x.flatten(1)[:, :2]

    video = np.random.default_rng(0).integers(0, 256, size=(1, 3, 4, 4, 3), dtype=np.uint8)
    i3d_features(video, detector)
    x = seen[0][0]  # (3, T, H, W)
    assert MIN_I3D_FRAMES == 10 and x.shape == (3, 10, 4, 4) and -1 <= x.min() and x.max() <= 1
    frames = torch.from_numpy(video[0]).permute(3, 0, 1, 2).float() / 127.5 - 1
    order = [0] * 4 + [1] + [2] * 5
    assert torch.allclose(x, frames[:, order])


def test_load_i3d_errors_name_the_file(tmp_path):
    missing = tmp_path / "nowhere" / "i3d_torchscript.pt"
    with pytest.raises(FileNotFoundError, match=str(missing)):
        load_i3d(missing)
    state_dict = tmp_path / "i3d_pretrained_400.pt"
    torch.save({"w": torch.zeros(2)}, state_dict)
    with pytest.raises(ValueError, match=rf"{state_dict}: not a TorchScript module"):
        load_i3d(state_dict)


# --------------------------------------------------------------------------------------------
# LPIPS
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def alexnet_file(tmp_path_factory) -> tuple[Path, dict]:
    """A randomly initialised torchvision AlexNet state dict: the user's backbone file."""
    from torchvision.models import alexnet

    torch.manual_seed(0)
    state = alexnet().state_dict()
    path = tmp_path_factory.mktemp("weights") / "alexnet-owt-7be5be79.pth"
    torch.save(state, path)
    return path, state


def test_lpips_loads_the_backbone_file_and_the_packaged_linear_layers(alexnet_file):
    import lpips

    path, state = alexnet_file
    model = load_lpips(path, "alex")
    assert torch.equal(model.net.slice1[0].weight, state["features.0.weight"])
    assert torch.equal(getattr(model.net.slice5, "10").bias, state["features.10.bias"])  # slices keep torchvision's indices
    packaged = torch.load(Path(lpips.__file__).parent / "weights" / "v0.1" / "alex.pth", map_location="cpu", weights_only=True)
    own = model.state_dict()
    assert len(packaged) == 5 and all(torch.equal(own[k], v) for k, v in packaged.items())

    rng = np.random.default_rng(0)
    x = rng.integers(0, 256, size=(3, 32, 32, 3), dtype=np.uint8)
    y = rng.integers(0, 256, size=(3, 32, 32, 3), dtype=np.uint8)
    assert lpips_distance(x, x, model) == 0.0
    d = lpips_distance(x, y, model, batch_size=2)
    assert d > 0 and d == pytest.approx(lpips_distance(y, x, model), rel=1e-6)
    with pytest.raises(ValueError, match="at least 31 px"):
        lpips_distance(x[:, :16, :16], y[:, :16, :16], model)


def test_lpips_rejects_another_architecture_and_missing_files(tmp_path):
    from torchvision.models import resnet18

    path = tmp_path / "resnet18.pth"
    torch.save(resnet18().state_dict(), path)
    with pytest.raises(ValueError, match=rf"{path}: not a torchvision alexnet state dict"):
        load_lpips(path, "alex")
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "none.pth")):
        load_lpips(tmp_path / "none.pth", "alex")
    with pytest.raises(ValueError, match="one of"):
        load_lpips(path, "resnet")


# --------------------------------------------------------------------------------------------
# stp maskvit predict
# --------------------------------------------------------------------------------------------
def test_predict_writes_lpips_and_fvd_only_when_weights_are_given(tmp_path, alexnet_file, i3d_file):
    """An untrained toy model on 3 stored 32 px clips: numeric LPIPS / FVD rows with the weight files,
    the "not computed" strings naming the config keys without them."""
    from maskvit.config import MaskViTRunConfig
    from maskvit.pipeline import step_predict
    from maskvit.model import MaskViT, save_maskvit
    from maskvit.tokenizer import VQTokenizer, to_model_range
    from stp.config import load_config

    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, size=(3, 3, 32, 32, 3), dtype=np.uint8)
    np.savez_compressed(tmp_path / "videos_heldout.npz", frames=frames, actions=rng.uniform(-1, 1, (3, 3, 4)).astype(np.float32))
    overrides = [
        f"run_dir={tmp_path}", "held_out_episodes=3", "videos.frames=3", "videos.image_size=32", "tokenizer.image_size=32",
        "tokenizer.channels=[8,16]", "tokenizer.latent_dim=16", "tokenizer.codebook_size=32", "tokenizer.codebook_dim=8",
        "model.codebook_size=32", "model.frames=3", "model.grid=16", "model.embed_dim=16", "model.depth=1", "model.num_heads=2",
        "model.spatial_window=[1,16,16]", "model.spatiotemporal_window=[3,4,4]", "decode.steps=2", "plan.horizon=2", "plan.replan_every=2",
    ]
    cfg = load_config(MaskViTRunConfig, "maskvit/cpu", overrides)
    torch.manual_seed(0)
    tokenizer = VQTokenizer(cfg.tokenizer).train()
    with torch.no_grad():  # one training-mode pass: the codebook's k-means initialisation
        tokenizer.quantizer(tokenizer.encoder(to_model_range(torch.from_numpy(frames)).flatten(0, 1)))
    save_maskvit(tmp_path / "maskvit.safetensors", MaskViT(cfg.model).eval(), tokenizer.eval())

    plain = step_predict(cfg, str(tmp_path / "maskvit.safetensors"), media=0)
    assert plain["lpips"].startswith("not computed: set metrics.lpips_weights=") and "alexnet-owt-7be5be79.pth" in plain["lpips"]
    assert plain["fvd"].startswith("not computed: set metrics.i3d_weights=")
    assert "lpips" not in plain["maskvit"] and "fvd" not in plain["maskvit"]

    cfg = load_config(MaskViTRunConfig, "maskvit/cpu", [*overrides, f"metrics.lpips_weights={alexnet_file[0]}",
                                                         f"metrics.i3d_weights={i3d_file}"])
    step_predict(cfg, str(tmp_path / "maskvit.safetensors"), media=0, out="predict_metrics")
    results = json.loads((tmp_path / "predict_metrics" / "metrics.json").read_text())
    for name in ("maskvit", "copy_last_frame", "tokenizer_reconstruction"):
        assert results[name]["lpips"] > 0 and np.isfinite(results[name]["fvd"])
    assert results["fvd"]["num_videos"] == 3 and results["fvd"]["frames"] == 3 and results["fvd"]["i3d_frames"] == 10
    assert "under 256" in results["fvd"]["warning"] and results["lpips"]["net"] == "alex"


# --------------------------------------------------------------------------------------------
# The tokenizer's perceptual loss (VQ-GAN's LPIPS term) from the same user-supplied weights
# --------------------------------------------------------------------------------------------
def test_tokenizer_perceptual_loss_is_lpips_of_the_reconstruction(alexnet_file):
    """loss = L1 + L2 + commitment + w * LPIPS(recon, frames); the gradient reaches the tokenizer, not LPIPS,
    and LPIPS stays in eval mode (no dropout) while the tokenizer trains."""
    from maskvit.metrics import load_lpips
    from maskvit.tokenizer import TokenizerConfig, TokenizerTraining, VQTokenizer
    from stp.config import ConfigError, load_config
    from maskvit.config import MaskViTRunConfig

    path, _ = alexnet_file
    cfg = dict(image_size=32, channels=(8, 16, 16), latent_dim=16, codebook_size=32, codebook_dim=8, kmeans_init=False)
    frames = torch.rand(4, 3, 32, 32) * 2 - 1
    torch.manual_seed(0)
    weighted = TokenizerTraining(VQTokenizer(TokenizerConfig(**cfg, perceptual_weight=0.5, perceptual_weights=str(path),
                                                             perceptual_net="alex"))).train()
    assert not weighted.perceptual.training
    weighted({"frames": frames})  # a training batch
    out = weighted.eval()({"frames": frames})  # eval: the codebook stays fixed for the recomputation below
    with torch.no_grad():
        recon = weighted.tokenizer.decoder(weighted.tokenizer.quantize(frames)[0])
        expected = load_lpips(path, "alex")(recon, frames).mean()
    assert torch.allclose(out["perceptual"], expected, atol=1e-5)
    assert torch.allclose(out["loss"], out["l1"] + out["l2"] + out["commit"] + 0.5 * expected, atol=1e-5)
    out = weighted.train()({"frames": frames})
    assert not weighted.perceptual.training
    out["loss"].backward()
    assert weighted.tokenizer.decoder.net[0].weight.grad.abs().sum() > 0
    assert all(p.grad is None for p in weighted.perceptual.parameters())
    with pytest.raises(ConfigError, match="tokenizer.perceptual_weight=1.0 needs tokenizer.perceptual_weights"):
        load_config(MaskViTRunConfig, "maskvit/cpu", ["tokenizer.perceptual_weight=1.0"])
