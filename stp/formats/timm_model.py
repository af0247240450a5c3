"""`timm-model`: any timm architecture by name plus a local weights file (DINOv2 with patch 14 and
register tokens, CLIP ViTs, ResNets, ...), frozen, with the architecture's own preprocessing.

    load_encoder("timm-model:dinov2_vits14_reg4.safetensors", model="vit_small_patch14_reg4_dinov2", pool="cls")

The model is `timm.create_model(model, pretrained=False, num_classes=0, **model_kwargs)` (nothing
is downloaded) and the file (.safetensors / .pth / .bin, optionally under "model" / "state_dict")
goes through the architecture's own `checkpoint_filter_fn` (converts original DINOv2 / OpenAI CLIP
names, resamples position embeddings) and then `load_state_dict(strict=True)`, classifier dropped.
Preprocessing = timm's data config of the architecture (mean, std, crop_pct, input size; `image_size`
overrides the size, resampling a ViT's position embedding). Pooling: `cls` (token 0 of
`forward_features`, after the final norm), `mean` (the mean of the patch tokens after the
class / register tokens, after the final norm) or `head` (the model's own head-less output,
`model(x)` with num_classes=0: timm's global pool, e.g. a ResNet's average pool); default `cls` for
models with a class token, else `head`.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import torch
import torch.nn as nn

from stp.checkpoint import read_checkpoint
from stp.encoder import Encoder
from stp.errors import CheckpointError
from stp.formats import EncoderFormat, register_format
from stp.formats._foreign import POOLS, check_pool, pool_tokens


class TimmBackbone(nn.Module):
    """A head-less timm model whose forward is the chosen pooling of its features."""

    def __init__(self, model: nn.Module, pool: str):
        super().__init__()
        self.model, self.pool = model, pool
        self.embed_dim = int(model.num_features)
        self.prefix = int(getattr(model, "num_prefix_tokens", 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.pool == "head":
            return self.model(x)
        return pool_tokens(self.model.forward_features(x), self.pool, self.prefix)


def build_model(model: str, path: str, image_size: int | None, model_kwargs: dict[str, Any]) -> nn.Module:
    import timm

    kwargs = dict(model_kwargs)
    try:
        if image_size is not None and "img_size" not in kwargs:
            try:  # a ViT builds its position embedding for the size
                return timm.create_model(model, pretrained=False, num_classes=0, img_size=image_size, **kwargs)
            except TypeError as error:  # a CNN takes any size and no img_size: the preprocessing resizes
                if "img_size" not in str(error):
                    raise
        return timm.create_model(model, pretrained=False, num_classes=0, **kwargs)
    except RuntimeError as error:  # timm: "Unknown model (...)"
        raise CheckpointError(f"{path}: timm-model {model!r}: {error}") from None
    except TypeError as error:
        raise CheckpointError(f"{path}: timm-model {model!r} does not take {sorted(kwargs)}: {error}") from None


def load_weights(net: nn.Module, model: str, path: str) -> None:
    """The file's tensors into `net` (timm's filter for the architecture, classifier dropped, strict)."""
    state, _ = read_checkpoint(path)
    filter_fn = getattr(sys.modules[type(net).__module__], "checkpoint_filter_fn", None)
    if filter_fn is not None:
        try:
            state = filter_fn(state, net)
        except Exception as error:  # shapes the filter cannot adapt: reported below as a mismatch
            raise CheckpointError(f"{path}: not timm {model!r} weights (timm's checkpoint filter failed: {error})") from None
    own = net.state_dict()
    classifier = net.pretrained_cfg.get("classifier") or "head"
    classifiers = classifier if isinstance(classifier, (list, tuple)) else [classifier]
    state = {k: v for k, v in state.items() if k in own or not k.startswith(tuple(f"{c}." for c in classifiers))}
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    shapes = [f"{k} {tuple(state[k].shape)} vs {tuple(own[k].shape)}" for k in own if k in state and state[k].shape != own[k].shape]
    if missing or unexpected or shapes:
        raise CheckpointError(f"{path}: expected the timm {model!r} layout ({len(own)} tensors, e.g. {', '.join(list(own)[:3])}); "
                              f"found missing {missing[:4]}, unexpected {unexpected[:4]}, shape mismatches {shapes[:3]}")
    net.load_state_dict(state, strict=True)


def load(path, model: str = "", pool: str | None = None, image_size: int | None = None, model_kwargs: dict | None = None,
         **_ignored) -> Encoder:
    import timm

    if not model:
        raise CheckpointError(f"{path}: timm-model needs the architecture name, model=... (e.g. vit_small_patch14_reg4_dinov2)")
    path = str(Path(path).expanduser())
    if not Path(path).exists():
        raise CheckpointError(f"checkpoint {path} does not exist")
    net = build_model(model, path, image_size, model_kwargs or {})
    load_weights(net, model, path)
    has_cls = getattr(net, "cls_token", None) is not None
    pool = check_pool(pool or ("cls" if has_cls else "head"), POOLS if has_cls else ("head",), path, f"timm {model!r}")
    data = timm.data.resolve_model_data_config(net)
    patch_embed = getattr(net, "patch_embed", None)
    size = image_size or (patch_embed.img_size[0] if getattr(patch_embed, "img_size", None) else data["input_size"][-1])
    settings = {"format": "timm-model", "model": model, "pool": pool, **({"model_kwargs": model_kwargs} if model_kwargs else {})}
    return Encoder(TimmBackbone(net, pool), int(size), tuple(data["mean"]), tuple(data["std"]), name=f"{model}-{pool}",
                   source=str(Path(path).resolve()), crop_pct=float(data.get("crop_pct", 1.0)), settings=settings)


FORMAT = register_format(EncoderFormat("timm-model", lambda path: False, load,
                                       "any timm architecture by name (model=...) + a local weights file"))
