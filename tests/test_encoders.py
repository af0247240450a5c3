"""Foreign encoders (docs/encoders.md): each layout built from a random init of its architecture
(tiny where the layout allows), saved the way its authors save it, loaded by stp.load_encoder and
compared with the same model's own forward."""

import sys

import numpy as np
import pytest
import timm
import torch
import torchvision
from safetensors.torch import save_file

from stp import load_encoder
from stp.errors import CheckpointError
from stp.models import create_model

TINY_VIT = dict(depth=2, embed_dim=48, num_heads=2)


def images(size, n=2, seed=0):
    return torch.randn(n, 3, size, size, generator=torch.Generator().manual_seed(seed))


def frozen(encoder):
    return not encoder.training and not any(p.requires_grad for p in encoder.parameters())


@torch.no_grad()
def test_timm_dinov2_registers_patch14_all_pools(tmp_path):
    torch.manual_seed(0)
    arch = "vit_small_patch14_reg4_dinov2"
    model = timm.create_model(arch, pretrained=False, num_classes=0, img_size=28, **TINY_VIT).eval()
    path = tmp_path / "dinov2_vits14_reg4.safetensors"
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(path))
    x = images(28)
    tokens = model.forward_features(x)  # (B, 1 + 4 registers + 4 patches, D)
    assert tokens.shape[1] == 1 + 4 + 4
    expected = {"cls": tokens[:, 0], "mean": tokens[:, 5:].mean(1), "head": model(x)}
    for pool, features in expected.items():
        encoder = load_encoder(f"timm-model:{path}", model=arch, pool=pool, image_size=28, model_kwargs=TINY_VIT)
        assert frozen(encoder) and encoder.image_size == 28 and encoder.embed_dim == 48
        assert encoder.settings["pool"] == pool
        torch.testing.assert_close(encoder(x), features, atol=1e-5, rtol=1e-5)
    assert not torch.allclose(expected["cls"], expected["mean"])
    assert encoder.mean == pytest.approx(timm.data.IMAGENET_DEFAULT_MEAN)
    # the same weights at another resolution: timm's filter resamples the position embedding
    bigger = load_encoder(f"timm-model:{path}", model=arch, image_size=42, model_kwargs=TINY_VIT)
    assert bigger.image_size == 42 and bigger(images(42)).shape == (2, 48)


@torch.no_grad()
def test_dinov2_original_layout_of_the_hub_checkpoints(tmp_path):
    """facebookresearch/dinov2 saves DinoVisionTransformer.state_dict(): mask_token, register_tokens and a
    pos_embed with the [CLS] position; timm's filter converts it (cls_token + pos_embed[:, 0])."""
    torch.manual_seed(0)
    arch = "vit_small_patch14_reg4_dinov2"
    model = timm.create_model(arch, pretrained=False, num_classes=0, img_size=28, **TINY_VIT).eval()
    model.cls_token.normal_(std=0.02)  # (timm inits it at 1e-6: the split below would be all rounding)
    state = dict(model.state_dict())
    cls_position = torch.randn(1, 1, 48) * 0.02
    state["register_tokens"] = state.pop("reg_token")
    state["cls_token"] = state["cls_token"] - cls_position
    state["pos_embed"] = torch.cat([cls_position, state["pos_embed"]], dim=1)
    state["mask_token"] = torch.zeros(1, 48)
    torch.save(state, tmp_path / "dinov2_vits14_reg4_pretrain.pth")
    encoder = load_encoder(f"timm-model:{tmp_path / 'dinov2_vits14_reg4_pretrain.pth'}", model=arch, image_size=28, model_kwargs=TINY_VIT)
    x = images(28)
    torch.testing.assert_close(encoder(x), model.forward_features(x)[:, 0], atol=1e-5, rtol=1e-5)


@torch.no_grad()
def test_timm_clip_vit_has_clip_preprocessing(tmp_path):
    torch.manual_seed(0)
    arch = "vit_base_patch16_clip_224"
    kwargs = dict(depth=1, embed_dim=32, num_heads=2)
    model = timm.create_model(arch, pretrained=False, num_classes=0, img_size=32, **kwargs).eval()
    path = tmp_path / "clip_vitb16.bin"
    torch.save(model.state_dict(), path)
    encoder = load_encoder(f"timm-model:{path}", model=arch, image_size=32, model_kwargs=kwargs)
    assert encoder.mean == pytest.approx(timm.data.OPENAI_CLIP_MEAN) and encoder.std == pytest.approx(timm.data.OPENAI_CLIP_STD)
    assert encoder.crop_pct == pytest.approx(0.95)
    x = images(32)
    torch.testing.assert_close(encoder(x), model.forward_features(x)[:, 0], atol=1e-5, rtol=1e-5)
    # preprocessing: frames of another size are resized to 32 / 0.95 and centre-cropped to 32
    frames = np.random.default_rng(0).integers(0, 256, (2, 64, 64, 3), dtype=np.uint8)
    assert encoder.preprocess(frames).shape == (2, 3, 32, 32)


@torch.no_grad()
def test_timm_resnet_head_pool_only(tmp_path):
    torch.manual_seed(0)
    model = timm.create_model("resnet18", pretrained=False).eval()  # with its ImageNet classifier, as released
    path = tmp_path / "resnet18.pth"
    torch.save({"state_dict": model.state_dict()}, path)
    encoder = load_encoder(f"timm-model:{path}", model="resnet18")
    x = images(32)
    torch.testing.assert_close(encoder(x), model.forward_head(model.forward_features(x), pre_logits=True), atol=1e-5, rtol=1e-5)
    assert encoder.embed_dim == 512 and encoder.settings["pool"] == "head"
    with pytest.raises(CheckpointError, match=r"resnet18.pth: pool='cls' is not available .* expected one of head$"):
        load_encoder(f"timm-model:{path}", model="resnet18", pool="cls")


def test_timm_model_errors_name_file_layout_and_found(tmp_path):
    dinov2 = timm.create_model("vit_small_patch14_reg4_dinov2", pretrained=False, num_classes=0, img_size=28, **TINY_VIT)
    save_file({k: v.contiguous() for k, v in dinov2.state_dict().items()}, str(tmp_path / "dinov2.safetensors"))
    with pytest.raises(CheckpointError, match=r"dinov2.safetensors: a timm ViT variant .*ls1.gamma.*load it as timm-model:PATH"):
        load_encoder(tmp_path / "dinov2.safetensors")  # detected as a plain timm ViT, which would drop registers / layer scale
    path = tmp_path / "wrong.safetensors"
    save_file({"conv.weight": torch.zeros(2, 3, 1, 1)}, str(path))
    with pytest.raises(CheckpointError, match=r"wrong.safetensors: expected the timm 'resnet18' layout .*found missing \['conv1.weight'"):
        load_encoder(f"timm-model:{path}", model="resnet18")
    with pytest.raises(CheckpointError, match="needs the architecture name, model="):
        load_encoder(f"timm-model:{path}")
    with pytest.raises(CheckpointError, match="not_a_model"):
        load_encoder(f"timm-model:{path}", model="not_a_model")


def r3m_checkpoint(path, arch):
    """R3M's save: {"r3m": DataParallel(R3M).state_dict(), ...} with the language heads beside the convnet."""
    convnet = getattr(torchvision.models, arch)(weights=None)
    convnet.fc = torch.nn.Identity()
    state = {f"module.convnet.{k}": v for k, v in convnet.state_dict().items()}
    state["module.lang_enc.weight"] = torch.zeros(4, 4)
    state["module.lang_rew.pred.0.weight"] = torch.zeros(4, 4)
    torch.save({"r3m": state, "optimizer": {"state": {}, "param_groups": []}}, path)
    return convnet.eval()


@torch.no_grad()
@pytest.mark.parametrize("arch,dim", [("resnet18", 512), ("resnet50", 2048)])
def test_r3m_layout(tmp_path, arch, dim):
    torch.manual_seed(0)
    convnet = r3m_checkpoint(tmp_path / "model.pt", arch)
    encoder = load_encoder(tmp_path / "model.pt")  # detected
    assert encoder.settings == {"format": "r3m", "model": arch, "pool": "head"} and encoder.embed_dim == dim and frozen(encoder)
    frames = np.random.default_rng(0).integers(0, 256, (2, 224, 224, 3), dtype=np.uint8)
    # R3M's forward at 224 px: obs / 255, ImageNet normalisation, convnet
    obs = torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255.0
    reference = convnet(torchvision.transforms.Normalize(timm.data.IMAGENET_DEFAULT_MEAN, timm.data.IMAGENET_DEFAULT_STD)(obs))
    torch.testing.assert_close(encoder(encoder.preprocess(frames)), reference, atol=1e-4, rtol=1e-4)


def test_r3m_errors(tmp_path):
    torch.save({"model": {"a": torch.zeros(1)}}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match=r"other.pt: expected the R3M layout \{\"r3m\".*found top-level keys \['model'\]"):
        load_encoder(f"r3m:{tmp_path / 'other.pt'}")
    torch.save({"r3m": {"module.convnet.conv1.weight": torch.zeros(64, 3, 7, 7)}}, tmp_path / "cut.pt")
    with pytest.raises(CheckpointError, match=r"cut.pt: R3M convnet with stage depths \(0, 0, 0, 0\)"):
        load_encoder(f"r3m:{tmp_path / 'cut.pt'}")


@torch.no_grad()
def test_vc1_and_mvp_mae_layouts(tmp_path):
    """MAE-style {"model": encoder + decoder + mask_token} files; pools as VC-1 / MVP compute them."""
    torch.manual_seed(0)
    mae = create_model("mae_vit_tiny_patch16", img_size=32).eval()
    torch.save({"model": mae.state_dict(), "epoch": 399}, tmp_path / "vc1_vitb.pth")
    x = images(32)
    pre_norm = []
    mae.norm.register_forward_hook(lambda m, args, out: pre_norm.append(args[0]))
    tokens = mae.forward_encoder(x)[0]
    cls = load_encoder(f"vc1:{tmp_path / 'vc1_vitb.pth'}")
    torch.testing.assert_close(cls(x), tokens[:, 0], atol=1e-5, rtol=1e-5)
    gap = load_encoder(f"vc1:{tmp_path / 'vc1_vitb.pth'}", pool="mean")  # vc_models global_pool: fresh fc_norm
    expected = torch.nn.functional.layer_norm(pre_norm[0][:, 1:].mean(1), (192,), eps=mae.norm.eps)
    torch.testing.assert_close(gap(x), expected, atol=1e-5, rtol=1e-5)
    mvp = load_encoder(f"mvp:{tmp_path / 'vc1_vitb.pth'}", pool="mean")
    torch.testing.assert_close(mvp(x), tokens[:, 1:].mean(1), atol=1e-5, rtol=1e-5)
    assert len({cls.fingerprint, gap.fingerprint, mvp.fingerprint}) == 3  # the embedding cache keys on the pooling


@torch.no_grad()
def test_vit_large_mvp_256(tmp_path):
    """ViT-L (1024 wide, 16 heads) at MVP's 256 px, 2 blocks to stay fast; heads inferred from the width."""
    vit = create_model("vit_large_patch16", img_size=256, depth=2).eval()
    torch.save({"model": vit.state_dict()}, tmp_path / "mae_pretrain_egosoup_vit_large_256.pth")
    encoder = load_encoder(f"mvp:{tmp_path / 'mae_pretrain_egosoup_vit_large_256.pth'}")
    assert encoder.image_size == 256 and encoder.backbone.vit.num_heads == 16 and encoder.embed_dim == 1024
    x = images(256, n=1)
    torch.testing.assert_close(encoder(x), vit(x), atol=1e-4, rtol=1e-4)


def test_mae_layout_errors(tmp_path):
    torch.save({"r3m": {}}, tmp_path / "r3m.pt")
    with pytest.raises(CheckpointError, match=r"r3m.pt: expected the vc1 layout \{\"model\".*found wrapper None with keys \['r3m'\]"):
        load_encoder(f"vc1:{tmp_path / 'r3m.pt'}")
    torch.save({"model": create_model("vit_tiny_patch16", img_size=32).state_dict()}, tmp_path / "v.pth")
    with pytest.raises(CheckpointError, match="pool='head' is not available for mvp"):
        load_encoder(f"mvp:{tmp_path / 'v.pth'}", pool="head")


MODULE = '''
import torch, torch.nn as nn

class Tiny(nn.Module):
    image_size = 32
    mean = (0.5, 0.5, 0.5)
    std = (0.25, 0.25, 0.25)
    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(3, 8, 4, 4)
    def forward(self, x):
        return self.conv(x).mean((2, 3))

def build(path=None, width=8):
    torch.manual_seed(0)
    model = Tiny()
    if path:
        model.load_state_dict(torch.load(path))
    return model
'''


@torch.no_grad()
def test_own_module_python_spec_and_module_format(tmp_path, monkeypatch):
    from stp.formats import ENCODER_FORMATS, register_format
    from stp.formats.module import module_format

    (tmp_path / "mylab_encoders.py").write_text(MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    import mylab_encoders

    reference = mylab_encoders.build()
    torch.save(reference.state_dict(), tmp_path / "mine.pt")
    encoder = load_encoder("python:mylab_encoders:build", path=str(tmp_path / "mine.pt"))
    assert encoder.embed_dim == 8 and encoder.image_size == 32 and encoder.mean == (0.5, 0.5, 0.5) and frozen(encoder)
    x = images(32)
    torch.testing.assert_close(encoder(x), reference(x))
    # registered like the built-ins (a package would name FORMAT under the stp.encoder_formats entry point)
    register_format(module_format("mine", mylab_encoders.build, detect=lambda path: path.name.startswith("mine")))
    try:
        detected = load_encoder(tmp_path / "mine.pt")
        assert detected.settings["format"] == "mine"
        torch.testing.assert_close(detected(x), reference(x))
    finally:
        ENCODER_FORMATS._items.pop("mine")
    with pytest.raises(CheckpointError, match="python:nowhere:build: cannot import build from nowhere"):
        load_encoder("python:nowhere:build")
    sys.modules.pop("mylab_encoders", None)
