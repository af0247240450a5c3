"""`vc1` and `mvp`: the MAE-style ViT checkpoints of VC-1 (facebookresearch/eai-vc, `vc1_vitb.pth` /
`vc1_vitl.pth`) and MVP (ir413/mvp, `mae_pretrain_*_vit_{small,base,large}.pth`): a torch file
{"model": timm/MAE-named encoder tensors (+ the MAE decoder and mask_token, dropped), ...}.

Architecture from the tensor shapes (ViT-S / B / L; MVP's ViT-L at 256 px keeps its 256 px),
ImageNet mean/std, the checkpoint's image size. Pooling, as each codebase does it:
  cls   [CLS] after the final norm (VC-1 `use_cls=True`, MVP `extract_feat`; the default)
  mean  VC-1's `global_pool`: the mean of the patch tokens before the final norm, then VC-1's
        fc_norm, which vc_models initialises fresh (weight 1, bias 0) instead of loading `norm`;
        MVP: the mean of the patch tokens after the final norm
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

from stp.checkpoint import checkpoint_layout, encoder_from_state, read_checkpoint
from stp.encoder import Encoder
from stp.errors import CheckpointError
from stp.formats import EncoderFormat, register_format
from stp.formats._foreign import check_pool, pool_tokens

LAYOUT = '{"model": MAE/timm ViT encoder tensors (patch_embed.proj.weight, cls_token, pos_embed, blocks.N.*, norm.*)}'


class PooledViT(nn.Module):
    """A stp.models.vit.VisionTransformer whose forward is the chosen pooling of its tokens."""

    def __init__(self, vit: nn.Module, pool: str, before_norm: bool):
        super().__init__()
        self.vit, self.pool, self.before_norm = vit, pool, before_norm
        self.embed_dim = vit.embed_dim
        self._pre_norm: torch.Tensor | None = None
        vit.norm.register_forward_hook(lambda _module, args, _output: setattr(self, "_pre_norm", args[0]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        tokens = self.vit.forward_encoder(x)[0]
        if self.pool == "mean" and self.before_norm:  # VC-1 global_pool: fresh LayerNorm (weight 1, bias 0)
            pooled = self._pre_norm[:, 1:].mean(dim=1)
            return F.layer_norm(pooled, (pooled.shape[-1],), eps=self.vit.norm.eps)
        return pool_tokens(tokens, self.pool, 1)


def make_loader(fmt: str, before_norm: bool):
    def load(path, pool: str | None = None, image_size: int | None = None, num_heads: int | None = None, **_ignored):
        path = Path(path).expanduser()
        layout = checkpoint_layout(path) if path.is_file() else None
        if layout is None or layout[0] != "model" or "patch_embed.proj.weight" not in layout[1]:
            found = "no such file" if not path.exists() else ("an unreadable file" if layout is None else
                                                             f"wrapper {layout[0]!r} with keys {sorted(layout[1])[:4]}")
            raise CheckpointError(f"{path}: expected the {fmt} layout {LAYOUT}, found {found}")
        pool = check_pool(pool or "cls", ("cls", "mean"), str(path), fmt)
        state, _ = read_checkpoint(path)
        state = {k: v for k, v in state.items() if not k.startswith(("decoder", "mask_token"))}
        vit = encoder_from_state(state, None, str(path), path.stem, image_size, num_heads).backbone
        size = vit.img_size[0]
        name = f"{fmt}-vit{vit.embed_dim}x{vit.depth}-{pool}"
        return Encoder(PooledViT(vit, pool, before_norm), size, name=name, source=str(path.resolve()),
                       settings={"format": fmt, "pool": pool})

    return load


VC1 = register_format(EncoderFormat("vc1", lambda path: False, make_loader("vc1", before_norm=True),
                                    "VC-1 (eai-vc) MAE ViT-B / ViT-L .pth, pool cls | mean (global_pool)"))
MVP = register_format(EncoderFormat("mvp", lambda path: False, make_loader("mvp", before_norm=False),
                                    "MVP MAE ViT-S / B / L .pth (ViT-L at 256 px), pool cls | mean"))
