"""MAE: masked image reconstruction with a lightweight decoder (He et al., facebookresearch/mae layout).

Names match `models_mae.py`: `decoder_embed`, `mask_token`, `decoder_pos_embed`, `decoder_blocks`,
`decoder_norm`, `decoder_pred`. The loss is the MSE over removed patches only, on norm-pix targets
(each target patch standardised by its own mean and variance) by default.
"""

from __future__ import annotations

import logging
from typing import Any

import torch
import torch.nn as nn

from stp.models.objective import Objective, register_objective
from stp.models.vit import Block, LayerNorm, VisionTransformer, init_weights, patchify, sincos_2d, unpatchify


def insert_mask_tokens(x: torch.Tensor, ids_restore: torch.Tensor, mask_token: torch.Tensor) -> torch.Tensor:
    """(B, 1 + kept, D) decoder tokens -> (B, 1 + L, D) with mask tokens at removed places, original order."""
    B, _, D = x.shape
    L = ids_restore.shape[1]
    mask_tokens = mask_token.expand(B, L + 1 - x.shape[1], D)
    patches = torch.cat([x[:, 1:, :], mask_tokens], dim=1)
    patches = torch.gather(patches, 1, ids_restore.unsqueeze(-1).expand(-1, -1, D))
    return torch.cat([x[:, :1, :], patches], dim=1)


def reconstruction_loss(
    images: torch.Tensor, pred: torch.Tensor, mask: torch.Tensor, patch_size: int, norm_pix_loss: bool = True
) -> torch.Tensor:
    """Mean per-patch MSE over removed patches (mask == 1) only."""
    target = patchify(images, patch_size)
    if norm_pix_loss:
        mean = target.mean(dim=-1, keepdim=True)
        var = target.var(dim=-1, keepdim=True)
        target = (target - mean) / (var + 1e-6) ** 0.5
    loss = ((pred - target) ** 2).mean(dim=-1)
    return (loss * mask).sum() / mask.sum().clamp(min=1)


def unnormalize_prediction(images: torch.Tensor, pred: torch.Tensor, patch_size: int, norm_pix_loss: bool) -> torch.Tensor:
    """Bring a norm-pix prediction back to the input's scale using each target patch's statistics (previews)."""
    if not norm_pix_loss:
        return pred
    target = patchify(images, patch_size)
    mean = target.mean(dim=-1, keepdim=True)
    var = target.var(dim=-1, keepdim=True)
    return pred * (var + 1e-6) ** 0.5 + mean


class MaskedAutoencoderViT(VisionTransformer):
    """ViT encoder + MAE decoder. `forward(batch)` takes `{"frames": (B, T, 3, H, W)}` and uses frame 0."""

    objective = "mae"

    def __init__(
        self,
        img_size: int | tuple[int, int] = 224,
        patch_size: int = 16,
        in_chans: int = 3,
        embed_dim: int = 768,
        depth: int = 12,
        num_heads: int = 12,
        mlp_ratio: float = 4.0,
        decoder_embed_dim: int = 512,
        decoder_depth: int = 8,
        decoder_num_heads: int = 16,
        mask_ratio: float = 0.75,
        norm_pix_loss: bool = True,
    ):
        super().__init__(img_size, patch_size, in_chans, embed_dim, depth, num_heads, mlp_ratio)
        if not 0.0 < mask_ratio < 1.0:
            raise ValueError(f"MAE mask_ratio must be in (0, 1), got {mask_ratio}")
        self.mask_ratio = mask_ratio
        self.norm_pix_loss = norm_pix_loss
        num_patches = self.patch_embed.num_patches
        self.decoder_embed = nn.Linear(embed_dim, decoder_embed_dim)
        self.mask_token = nn.Parameter(torch.zeros(1, 1, decoder_embed_dim))
        self.decoder_pos_embed = nn.Parameter(torch.zeros(1, num_patches + 1, decoder_embed_dim), requires_grad=False)
        self.decoder_blocks = nn.ModuleList(
            [Block(decoder_embed_dim, decoder_num_heads, mlp_ratio) for _ in range(decoder_depth)]
        )
        self.decoder_norm = LayerNorm(decoder_embed_dim)
        self.decoder_pred = nn.Linear(decoder_embed_dim, patch_size**2 * in_chans)
        self.decoder_pos_embed.data.copy_(
            torch.from_numpy(sincos_2d(decoder_embed_dim, self.patch_embed.grid_size)).unsqueeze(0)
        )
        nn.init.normal_(self.mask_token, std=0.02)
        for module in [self.decoder_embed, self.decoder_blocks, self.decoder_norm, self.decoder_pred]:
            module.apply(init_weights)

    def forward_decoder(self, latent: torch.Tensor, ids_restore: torch.Tensor) -> torch.Tensor:
        x = insert_mask_tokens(self.decoder_embed(latent), ids_restore, self.mask_token) + self.decoder_pos_embed
        for block in self.decoder_blocks:
            x = block(x)
        return self.decoder_pred(self.decoder_norm(x))[:, 1:, :]

    def reconstruct(self, images: torch.Tensor, noise: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        latent, mask, ids_restore = self.forward_encoder(images, self.mask_ratio, noise)
        pred = self.forward_decoder(latent, ids_restore)
        loss = reconstruction_loss(images, pred, mask, self.patch_size, self.norm_pix_loss)
        return {"loss": loss, "pred": pred, "mask": mask}

    def forward(self, batch: dict[str, torch.Tensor] | torch.Tensor) -> dict[str, torch.Tensor]:
        """`batch["mask_noise"]` (B, T, L), when present, fixes the masks (see random_masking)."""
        if not isinstance(batch, dict):
            batch = {"frames": batch.unsqueeze(1)}
        noise = batch.get("mask_noise")
        out = self.reconstruct(batch["frames"][:, 0], None if noise is None else noise[:, 0])
        return {"loss": out["loss"]}

    @torch.no_grad()
    def preview(self, batch: dict[str, torch.Tensor]) -> list[dict[str, torch.Tensor]]:
        """Rows of (input, masked, prediction) images for the reconstruction preview grid."""
        images = batch["frames"][:, 0]
        out = self.reconstruct(images)
        return [preview_row(self, images, out["pred"], out["mask"], "current")]


def preview_row(
    model: VisionTransformer, images: torch.Tensor, pred: torch.Tensor, mask: torch.Tensor, label: str
) -> dict[str, torch.Tensor]:
    """Input, masked input and prediction (pasted over the visible patches), in the input's normalisation."""
    p = model.patch_size
    grid = model.grid_size
    pred = unnormalize_prediction(images, pred, p, getattr(model, "norm_pix_loss", True))
    pixel_mask = unpatchify(mask.unsqueeze(-1).expand(-1, -1, p * p * images.shape[1]), p, grid, images.shape[1])
    prediction = unpatchify(pred, p, grid, images.shape[1])
    return {
        "label": label,
        "input": images,
        "masked": images * (1 - pixel_mask),  # removed patches shown as the mean colour
        "prediction": images * (1 - pixel_mask) + prediction * pixel_mask,
    }


# --------------------------------------------------------------------------------------------
# The objective: decoder sizes by encoder size, and from a checkpoint (init_from); STP shares them
# --------------------------------------------------------------------------------------------
log = logging.getLogger("stp.models")


def paper_decoder(size: str) -> dict[str, Any]:
    small = size in ("tiny", "small")
    return dict(decoder_embed_dim=256 if small else 512, decoder_depth=4 if small else 8, decoder_num_heads=8 if small else 16)


def decoder_depth(state: dict[str, torch.Tensor], prefix: str) -> int:
    return 1 + max((int(k.split(".")[1]) for k in state if k.startswith(prefix)), default=-1)


def decoder_width(state: dict[str, torch.Tensor], kwargs: dict[str, Any]) -> dict[str, Any]:
    """The checkpoint's decoder width wins over the config's, so that its decoders load (the released STP: 512 / 16)."""
    kwargs = dict(kwargs)
    decoder_embed = state.get("decoder_embed_2.weight", state.get("decoder_embed.weight"))
    if decoder_embed is None:
        return kwargs
    dim = int(decoder_embed.shape[0])
    if kwargs.get("decoder_embed_dim") not in (None, dim):
        log.info("init_from: decoder width %d from the checkpoint (config said %s)", dim, kwargs["decoder_embed_dim"])
    kwargs["decoder_embed_dim"] = dim
    if dim % kwargs.get("decoder_num_heads", 16):
        kwargs["decoder_num_heads"] = 16 if dim % 16 == 0 else 8
    return kwargs


def adapt_mae(state: dict[str, torch.Tensor], kwargs: dict[str, Any]) -> dict[str, Any]:
    kwargs = decoder_width(state, kwargs)
    depth = decoder_depth(state, "decoder_blocks.")
    if depth:
        kwargs["decoder_depth"] = depth
    return kwargs


OBJECTIVE = register_objective(Objective("mae", MaskedAutoencoderViT, paper_decoder, adapt_mae))
