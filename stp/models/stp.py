"""STP: spatiotemporal predictive pre-training with dual decoders (the STP paper, Sec. 3).

The current frame, masked at 75%, is reconstructed by a spatial decoder of standard blocks
(as MAE). The future frame, masked at 95%, is predicted by a temporal decoder whose blocks are
self-attention over the future tokens, cross-attention to the context Z_c, and an FFN. Z_c is the
current frame's encoder output (with CLS) projected by the temporal branch's `decoder_embed_2`;
it is the same tensor in every block (never updated) and is not detached, so the temporal loss
trains the encoder through it. Loss = w_s * MSE_spatial + w_t * MSE_temporal on norm-pix targets.

Names equal the released ViT-B/16 checkpoint (434 tensors): `decoder_embed_{1,2}`, `mask_token`,
`decoder_pos_embed`, `decoder_blocks_1.*` (timm Block), `decoder_blocks_2.*` (norm1, self_attn,
query_norm, context_norm, cross_attn.{q,kv,proj}, norm2, mlp), `decoder_norm`, `decoder_pred_{1,2}`.

Ablations of the paper's Table 2 by constructor arguments: `current_mask_ratio` (0.75 / 0.5 / 0),
`spatial_prediction` (on/off), `future_mask_ratio` (0.95 / 0.9), `temporal_decoder`
("self_cross" / "joint_self") and `temporal_decoder_depth` (8 / 12).
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn as nn

from stp.models.mae import decoder_depth, decoder_width, insert_mask_tokens, paper_decoder, preview_row, reconstruction_loss
from stp.models.objective import Objective, register_objective
from stp.models.vit import Attention, Block, attention, LayerNorm, Mlp, VisionTransformer, init_weights, sincos_2d


class CrossAttention(nn.Module):
    """Queries from the future tokens, keys/values from the fixed context (names q, kv, proj)."""

    def __init__(self, dim: int, num_heads: int, qkv_bias: bool = True):
        super().__init__()
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        self.q = nn.Linear(dim, dim, bias=qkv_bias)
        self.kv = nn.Linear(dim, dim * 2, bias=qkv_bias)
        self.proj = nn.Linear(dim, dim)
        self.fused = True  # False: the explicit softmax(QK^T)V (see vit.Attention)

    def forward(self, x: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        B, N, C = x.shape
        M = context.shape[1]
        q = self.q(x).reshape(B, N, self.num_heads, self.head_dim).transpose(1, 2)
        k, v = self.kv(context).reshape(B, M, 2, self.num_heads, self.head_dim).permute(2, 0, 3, 1, 4).unbind(0)
        x = attention(q, k, v, fused=self.fused)
        return self.proj(x.transpose(1, 2).reshape(B, N, C))


class SelfCrossBlock(nn.Module):
    """x = x + SA(norm1(x)); x = x + CA(query_norm(x), context_norm(ctx)); x = x + MLP(norm2(x))."""

    def __init__(self, dim: int, num_heads: int, mlp_ratio: float = 4.0, qkv_bias: bool = True):
        super().__init__()
        self.norm1 = LayerNorm(dim)
        self.self_attn = Attention(dim, num_heads, qkv_bias)
        self.query_norm = LayerNorm(dim)
        self.context_norm = LayerNorm(dim)
        self.cross_attn = CrossAttention(dim, num_heads, qkv_bias)
        self.norm2 = LayerNorm(dim)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))

    def forward(self, x: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        x = x + self.self_attn(self.norm1(x))
        x = x + self.cross_attn(self.query_norm(x), self.context_norm(context))
        return x + self.mlp(self.norm2(x))


def _check_decoders(temporal_decoder: str, current_mask_ratio: float, future_mask_ratio: float, spatial_prediction: bool) -> None:
    """STPViT's decoder settings: a known temporal decoder, mask ratios in range, something to reconstruct."""
    if temporal_decoder not in ("self_cross", "joint_self"):
        raise ValueError(f"temporal_decoder must be 'self_cross' or 'joint_self', got {temporal_decoder!r}")
    if not 0.0 <= current_mask_ratio < 1.0 or not 0.0 < future_mask_ratio < 1.0:
        raise ValueError(f"mask ratios out of range: current {current_mask_ratio}, future {future_mask_ratio}")
    if spatial_prediction and current_mask_ratio == 0.0:
        raise ValueError("spatial_prediction needs current_mask_ratio > 0 (nothing to reconstruct otherwise)")


class STPViT(VisionTransformer):
    """ViT encoder + spatial decoder + temporal decoder. `forward(batch)` takes
    `{"frames": (B, 2, 3, H, W)}` (current frame, future frame `interval` later)."""

    objective = "stp"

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
        temporal_decoder: str = "self_cross",
        temporal_decoder_depth: int | None = None,
        current_mask_ratio: float = 0.75,
        future_mask_ratio: float = 0.95,
        spatial_prediction: bool = True,
        spatial_loss_weight: float = 1.0,
        temporal_loss_weight: float = 1.0,
        norm_pix_loss: bool = True,
    ):
        super().__init__(img_size, patch_size, in_chans, embed_dim, depth, num_heads, mlp_ratio)
        _check_decoders(temporal_decoder, current_mask_ratio, future_mask_ratio, spatial_prediction)
        self.temporal_decoder = temporal_decoder
        self.current_mask_ratio = current_mask_ratio
        self.future_mask_ratio = future_mask_ratio
        self.spatial_prediction = spatial_prediction
        self.spatial_loss_weight = spatial_loss_weight
        self.temporal_loss_weight = temporal_loss_weight
        self.norm_pix_loss = norm_pix_loss
        self.pair_encoding = True  # False: the released code's two encoder passes (forward_pair_encoder)
        num_patches = self.patch_embed.num_patches
        pixels_per_patch = patch_size**2 * in_chans
        temporal_depth = temporal_decoder_depth or decoder_depth

        if spatial_prediction:
            self.decoder_embed_1 = nn.Linear(embed_dim, decoder_embed_dim)
        self.decoder_embed_2 = nn.Linear(embed_dim, decoder_embed_dim)
        self.mask_token = nn.Parameter(torch.zeros(1, 1, decoder_embed_dim))
        self.decoder_pos_embed = nn.Parameter(torch.zeros(1, num_patches + 1, decoder_embed_dim), requires_grad=False)
        if spatial_prediction:
            self.decoder_blocks_1 = nn.ModuleList(
                [Block(decoder_embed_dim, decoder_num_heads, mlp_ratio) for _ in range(decoder_depth)]
            )
        temporal_block = SelfCrossBlock if temporal_decoder == "self_cross" else Block
        self.decoder_blocks_2 = nn.ModuleList(
            [temporal_block(decoder_embed_dim, decoder_num_heads, mlp_ratio) for _ in range(temporal_depth)]
        )
        self.decoder_norm = LayerNorm(decoder_embed_dim)
        if spatial_prediction:
            self.decoder_pred_1 = nn.Linear(decoder_embed_dim, pixels_per_patch)
        self.decoder_pred_2 = nn.Linear(decoder_embed_dim, pixels_per_patch)

        self.decoder_pos_embed.data.copy_(
            torch.from_numpy(sincos_2d(decoder_embed_dim, self.patch_embed.grid_size)).unsqueeze(0)
        )
        nn.init.normal_(self.mask_token, std=0.02)
        for name, module in self.named_children():
            if name.startswith("decoder_"):
                module.apply(init_weights)

    def forward_spatial_decoder(self, latent_current: torch.Tensor, ids_restore: torch.Tensor) -> torch.Tensor:
        x = insert_mask_tokens(self.decoder_embed_1(latent_current), ids_restore, self.mask_token)
        x = x + self.decoder_pos_embed
        for block in self.decoder_blocks_1:
            x = block(x)
        return self.decoder_pred_1(self.decoder_norm(x))[:, 1:, :]

    def forward_temporal_decoder(
        self, latent_future: torch.Tensor, ids_restore: torch.Tensor, latent_current: torch.Tensor
    ) -> torch.Tensor:
        x = insert_mask_tokens(self.decoder_embed_2(latent_future), ids_restore, self.mask_token)
        x = x + self.decoder_pos_embed
        context = self.decoder_embed_2(latent_current)  # Z_c: fixed across blocks, not detached
        if self.temporal_decoder == "self_cross":
            for block in self.decoder_blocks_2:
                x = block(x, context)
        else:
            num_context = context.shape[1]
            x = torch.cat([context, x], dim=1)
            for block in self.decoder_blocks_2:
                x = block(x)
            x = x[:, num_context:]
        return self.decoder_pred_2(self.decoder_norm(x))[:, 1:, :]

    def forward_pair_encoder(
        self, current: torch.Tensor, future: torch.Tensor, noise_c: torch.Tensor | None, noise_f: torch.Tensor | None
    ) -> tuple[tuple[torch.Tensor, torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        """`forward_encoder` of both frames in one pass: one patch embedding of the 2B images, and the
        kept tokens of a pair side by side in one sequence [CLS_c, kept_c, CLS_f, kept_f] with a
        block-diagonal attention bias, so the two frames never attend to each other. Every token's
        output is the one the separate passes give (tested); the layers run once on twice the tokens."""
        B = current.shape[0]
        patches = self.patch_embed(torch.cat([current, future]))
        x_c, mask_c, ids_c = self.mask_tokens(patches[:B], self.current_mask_ratio, noise_c)
        x_f, mask_f, ids_f = self.mask_tokens(patches[B:], self.future_mask_ratio, noise_f)
        n_c, n_f = x_c.shape[1], x_f.shape[1]
        frame = torch.arange(n_c + n_f, device=x_c.device) >= n_c
        bias = torch.zeros(n_c + n_f, n_c + n_f, device=x_c.device).masked_fill_(frame[:, None] != frame[None, :], float("-inf"))
        x = self.forward_blocks(torch.cat([x_c, x_f], dim=1), bias)
        return (x[:, :n_c], mask_c, ids_c), (x[:, n_c:], mask_f, ids_f)

    def predict(
        self, current: torch.Tensor, future: torch.Tensor, noise: torch.Tensor | None = None, reference: bool = False
    ) -> dict[str, torch.Tensor]:
        """`noise` (B, 2, L), when given, fixes the current and future masks. `reference=True` encodes
        the two frames in two separate passes, as the released code (same loss; benchmarks, tests)."""
        noise_c, noise_f = (None, None) if noise is None else (noise[:, 0], noise[:, 1])
        if reference:
            latent_c, mask_c, ids_c = self.forward_encoder(current, self.current_mask_ratio, noise_c)
            latent_f, mask_f, ids_f = self.forward_encoder(future, self.future_mask_ratio, noise_f)
        else:
            (latent_c, mask_c, ids_c), (latent_f, mask_f, ids_f) = self.forward_pair_encoder(current, future, noise_c, noise_f)
        pred_f = self.forward_temporal_decoder(latent_f, ids_f, latent_c)
        loss_t = reconstruction_loss(future, pred_f, mask_f, self.patch_size, self.norm_pix_loss)
        out = {"loss_temporal": loss_t, "pred_future": pred_f, "mask_future": mask_f, "mask_current": mask_c}
        loss = self.temporal_loss_weight * loss_t
        if self.spatial_prediction:
            pred_c = self.forward_spatial_decoder(latent_c, ids_c)
            loss_s = reconstruction_loss(current, pred_c, mask_c, self.patch_size, self.norm_pix_loss)
            loss = loss + self.spatial_loss_weight * loss_s
            out.update(loss_spatial=loss_s, pred_current=pred_c)
        out["loss"] = loss
        return out

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        frames = batch["frames"]
        if frames.ndim != 5 or frames.shape[1] < 2:
            raise ValueError(f"STP needs frame pairs (B, 2, 3, H, W), got {tuple(frames.shape)}")
        out = self.predict(frames[:, 0], frames[:, 1], batch.get("mask_noise"), reference=not self.pair_encoding)
        return {key: value for key, value in out.items() if key.startswith("loss")}

    @torch.no_grad()
    def preview(self, batch: dict[str, torch.Tensor]) -> list[dict[str, torch.Tensor]]:
        """Rows like the STP paper's Figure 6: current and future frame, each input / masked / prediction."""
        current, future = batch["frames"][:, 0], batch["frames"][:, 1]
        out = self.predict(current, future)
        rows = []
        if self.spatial_prediction:
            rows.append(preview_row(self, current, out["pred_current"], out["mask_current"], "current"))
        rows.append(preview_row(self, future, out["pred_future"], out["mask_future"], "future"))
        return rows


def adapt_stp(state: dict[str, torch.Tensor], kwargs: dict[str, Any]) -> dict[str, Any]:
    """Decoder width and spatial / temporal depths from a checkpoint (init_from)."""
    kwargs = decoder_width(state, kwargs)
    spatial, temporal = decoder_depth(state, "decoder_blocks_1."), decoder_depth(state, "decoder_blocks_2.")
    if temporal:
        kwargs["decoder_depth"] = spatial or temporal
        if spatial and temporal != spatial:
            kwargs["temporal_decoder_depth"] = temporal
    return kwargs


OBJECTIVE = register_objective(Objective("stp", STPViT, paper_decoder, adapt_stp))
