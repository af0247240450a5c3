"""The ViT encoder shared by every objective (MAE, STP, MaskViT), in the timm / MAE layout.

Parameter names follow timm's `VisionTransformer` and facebookresearch/mae exactly
(`cls_token`, `pos_embed`, `patch_embed.proj`, `blocks.{i}.{norm1,attn.qkv,attn.proj,norm2,mlp.fc1,mlp.fc2}`,
`norm`), so released STP / MAE / timm weights load without a conversion table.

The trunk (`Block`) does not know about pixels: MaskViT feeds it token embeddings and an additive
attention bias (relative positions) and arranges it into window layers.
"""

from __future__ import annotations

from functools import partial

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from stp.models.objective import Objective, register_objective

LayerNorm = partial(nn.LayerNorm, eps=1e-6)


# --------------------------------------------------------------------------------------------
# Fixed 2-D sin-cos position embedding (MAE's get_2d_sincos_pos_embed, any grid h x w)
# --------------------------------------------------------------------------------------------
def sincos_1d(embed_dim: int, positions: np.ndarray) -> np.ndarray:
    """(M,) positions -> (M, embed_dim) as [sin(pos * omega), cos(pos * omega)]."""
    assert embed_dim % 2 == 0
    omega = np.arange(embed_dim // 2, dtype=np.float64) / (embed_dim / 2.0)
    omega = 1.0 / 10000**omega
    out = np.einsum("m,d->md", positions.reshape(-1).astype(np.float64), omega)
    return np.concatenate([np.sin(out), np.cos(out)], axis=1)


def sincos_2d(embed_dim: int, grid_size: tuple[int, int], cls_token: bool = True) -> np.ndarray:
    """(1 + h*w, D) fixed embedding; the first half encodes the row, the second the column; CLS row zeros."""
    grid_h, grid_w = grid_size
    grid = np.meshgrid(np.arange(grid_w, dtype=np.float64), np.arange(grid_h, dtype=np.float64))
    # As in MAE: meshgrid(w, h) so grid[0] varies along columns; embed_h uses grid[0].
    emb = np.concatenate([sincos_1d(embed_dim // 2, grid[0]), sincos_1d(embed_dim // 2, grid[1])], axis=1)
    if cls_token:
        emb = np.concatenate([np.zeros([1, embed_dim]), emb], axis=0)
    return emb.astype(np.float32)


# --------------------------------------------------------------------------------------------
# Blocks
# --------------------------------------------------------------------------------------------
def attention_weights(q: torch.Tensor, k: torch.Tensor, attn_bias: torch.Tensor | None = None) -> torch.Tensor:
    """softmax(q k^T / sqrt(d) + bias), (B, heads, N, M): the reference code's explicit attention."""
    attn = (q * q.shape[-1] ** -0.5) @ k.transpose(-2, -1)
    if attn_bias is not None:
        attn = attn + attn_bias
    return attn.softmax(dim=-1)


def attention(
    q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, attn_bias: torch.Tensor | None = None, fused: bool = True
) -> torch.Tensor:
    """softmax(q k^T / sqrt(d) + bias) v through `scaled_dot_product_attention` (`fused`) or explicitly.

    On a CPU in bf16 / fp16 with gradients the explicit product runs even when `fused`: torch's CPU
    flash-attention backward in bf16 costs more than bf16 saves (with it the tiny STP step gained
    nothing from bf16; docs/models.md, Speed). Same function either way.
    """
    if fused and not (q.device.type == "cpu" and q.dtype != torch.float32 and torch.is_grad_enabled()):
        return F.scaled_dot_product_attention(q, k, v, attn_mask=attn_bias)
    return attention_weights(q, k, attn_bias) @ v


class Attention(nn.Module):
    """Multi-head self-attention with `scaled_dot_product_attention`.

    `fused = False` switches to the explicit softmax(QK^T)V of the reference code (benchmarks).
    `capture = True` makes the layer keep its attention weights in `attention_weights`
    (B, heads, N, N); it costs nothing when off.
    """

    def __init__(self, dim: int, num_heads: int = 8, qkv_bias: bool = True):
        super().__init__()
        if dim % num_heads != 0:
            raise ValueError(f"dim {dim} is not divisible by num_heads {num_heads}")
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        self.scale = self.head_dim**-0.5
        self.qkv = nn.Linear(dim, dim * 3, bias=qkv_bias)
        self.proj = nn.Linear(dim, dim)
        self.fused = True
        self.capture = False
        self.attention_weights: torch.Tensor | None = None

    def forward(self, x: torch.Tensor, attn_bias: torch.Tensor | None = None) -> torch.Tensor:
        B, N, C = x.shape
        qkv = self.qkv(x).reshape(B, N, 3, self.num_heads, self.head_dim).permute(2, 0, 3, 1, 4)
        q, k, v = qkv.unbind(0)
        if self.capture:
            attn = attention_weights(q, k, attn_bias)
            self.attention_weights = attn.detach()
            x = attn @ v
        else:
            x = attention(q, k, v, attn_bias, self.fused)
        return self.proj(x.transpose(1, 2).reshape(B, N, C))


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden_dim: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden_dim)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden_dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


class Block(nn.Module):
    """Pre-norm transformer block (timm `Block` names: norm1, attn, norm2, mlp)."""

    def __init__(self, dim: int, num_heads: int, mlp_ratio: float = 4.0, qkv_bias: bool = True):
        super().__init__()
        self.norm1 = LayerNorm(dim)
        self.attn = Attention(dim, num_heads, qkv_bias)
        self.norm2 = LayerNorm(dim)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))

    def forward(self, x: torch.Tensor, attn_bias: torch.Tensor | None = None) -> torch.Tensor:
        x = x + self.attn(self.norm1(x), attn_bias)
        return x + self.mlp(self.norm2(x))


class PatchEmbed(nn.Module):
    """Image (B, C, H, W) -> patch tokens (B, L, D) with a strided convolution (timm `patch_embed.proj`)."""

    def __init__(self, img_size: tuple[int, int], patch_size: int, in_chans: int, embed_dim: int):
        super().__init__()
        if img_size[0] % patch_size or img_size[1] % patch_size:
            raise ValueError(f"image size {img_size} is not divisible by the patch size {patch_size}")
        self.img_size = img_size
        self.patch_size = (patch_size, patch_size)
        self.grid_size = (img_size[0] // patch_size, img_size[1] // patch_size)
        self.num_patches = self.grid_size[0] * self.grid_size[1]
        self.proj = nn.Conv2d(in_chans, embed_dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if tuple(x.shape[-2:]) != self.img_size:
            raise ValueError(
                f"expected images of size {self.img_size[0]}x{self.img_size[1]}, got {x.shape[-2]}x{x.shape[-1]} "
                "(resize with the encoder's preprocess(), or build the model with img_size=...)"
            )
        return self.proj(x).flatten(2).transpose(1, 2)


# --------------------------------------------------------------------------------------------
# Masking and patch helpers
# --------------------------------------------------------------------------------------------
def random_masking(
    x: torch.Tensor, mask_ratio: float, noise: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """MAE's per-sample random masking.

    Keeps the first `int(L * (1 - mask_ratio))` tokens of an argsort of uniform `noise` (B, L)
    (drawn here when not given; the training loop passes noise fixed per sample so that resumed
    and multi-process runs draw the same masks). Returns (kept tokens (B, len_keep, D),
    mask (B, L) with 1 on removed patches, ids_restore (B, L)).
    """
    B, L, D = x.shape
    len_keep = int(L * (1 - mask_ratio))
    if noise is None:
        noise = torch.rand(B, L, device=x.device)
    ids_shuffle = torch.argsort(noise, dim=1)
    ids_restore = torch.argsort(ids_shuffle, dim=1)
    ids_keep = ids_shuffle[:, :len_keep]
    x_kept = torch.gather(x, 1, ids_keep.unsqueeze(-1).expand(-1, -1, D))
    mask = torch.ones(B, L, device=x.device)
    mask[:, :len_keep] = 0
    mask = torch.gather(mask, 1, ids_restore)
    return x_kept, mask, ids_restore


def patchify(images: torch.Tensor, patch_size: int) -> torch.Tensor:
    """(B, 3, H, W) -> (B, L, p*p*3), row-major patches, pixels ordered (p, q, c) as MAE."""
    B, C, H, W = images.shape
    p = patch_size
    h, w = H // p, W // p
    x = images.reshape(B, C, h, p, w, p)
    x = torch.einsum("nchpwq->nhwpqc", x)
    return x.reshape(B, h * w, p * p * C)


def unpatchify(patches: torch.Tensor, patch_size: int, grid_size: tuple[int, int], channels: int = 3) -> torch.Tensor:
    """Inverse of `patchify`: (B, L, p*p*C) -> (B, C, H, W)."""
    B = patches.shape[0]
    p = patch_size
    h, w = grid_size
    x = patches.reshape(B, h, w, p, p, channels)
    x = torch.einsum("nhwpqc->nchpwq", x)
    return x.reshape(B, channels, h * p, w * p)


def init_weights(module: nn.Module) -> None:
    """MAE's initialisation: xavier-uniform linears, zero biases, unit LayerNorms."""
    if isinstance(module, nn.Linear):
        nn.init.xavier_uniform_(module.weight)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, nn.LayerNorm):
        nn.init.ones_(module.weight)
        nn.init.zeros_(module.bias)


# --------------------------------------------------------------------------------------------
# Encoder
# --------------------------------------------------------------------------------------------
class VisionTransformer(nn.Module):
    """ViT encoder with a [CLS] token and a fixed 2-D sin-cos position embedding.

    `forward_encoder(x, mask_ratio)` is MAE's encoder (position embedding added before masking,
    CLS prepended after); `forward(x)` returns the (B, D) [CLS] feature after the final norm.
    """

    def __init__(
        self,
        img_size: int | tuple[int, int] = 224,
        patch_size: int = 16,
        in_chans: int = 3,
        embed_dim: int = 768,
        depth: int = 12,
        num_heads: int = 12,
        mlp_ratio: float = 4.0,
    ):
        super().__init__()
        img_size = (img_size, img_size) if isinstance(img_size, int) else tuple(img_size)
        self.img_size = img_size
        self.patch_size = patch_size
        self.in_chans = in_chans
        self.embed_dim = embed_dim
        self.depth = depth
        self.num_heads = num_heads
        self.mlp_ratio = mlp_ratio
        self.patch_embed = PatchEmbed(img_size, patch_size, in_chans, embed_dim)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, embed_dim))
        num_patches = self.patch_embed.num_patches
        self.pos_embed = nn.Parameter(torch.zeros(1, num_patches + 1, embed_dim), requires_grad=False)
        self.blocks = nn.ModuleList([Block(embed_dim, num_heads, mlp_ratio) for _ in range(depth)])
        self.norm = LayerNorm(embed_dim)
        self._init_encoder()

    def _init_encoder(self) -> None:
        self.pos_embed.data.copy_(torch.from_numpy(sincos_2d(self.embed_dim, self.patch_embed.grid_size)).unsqueeze(0))
        w = self.patch_embed.proj.weight.data
        nn.init.xavier_uniform_(w.view(w.shape[0], -1))
        nn.init.normal_(self.cls_token, std=0.02)
        for module in [self.blocks, self.norm]:
            module.apply(init_weights)

    @property
    def grid_size(self) -> tuple[int, int]:
        return self.patch_embed.grid_size

    @property
    def num_patches(self) -> int:
        """L, the length of the masking noise the training loop draws per frame."""
        return self.patch_embed.num_patches

    def mask_tokens(
        self, x: torch.Tensor, mask_ratio: float = 0.0, noise: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Patch embeddings (B, L, D) -> ([CLS] + kept tokens with positions (B, 1 + kept, D), mask, ids_restore)."""
        x = x + self.pos_embed[:, 1:, :]
        if mask_ratio > 0:
            x, mask, ids_restore = random_masking(x, mask_ratio, noise)
        else:
            B, L, _ = x.shape
            mask = x.new_zeros(B, L)
            ids_restore = torch.arange(L, device=x.device).expand(B, L)
        cls = (self.cls_token + self.pos_embed[:, :1, :]).expand(x.shape[0], -1, -1)
        return torch.cat([cls, x], dim=1), mask, ids_restore

    def forward_blocks(self, x: torch.Tensor, attn_bias: torch.Tensor | None = None) -> torch.Tensor:
        for block in self.blocks:
            x = block(x, attn_bias)
        return self.norm(x)

    def forward_encoder(
        self, x: torch.Tensor, mask_ratio: float = 0.0, noise: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Images -> (tokens (B, 1 + kept, D) after the final norm, mask (B, L), ids_restore (B, L))."""
        x, mask, ids_restore = self.mask_tokens(self.patch_embed(x), mask_ratio, noise)
        return self.forward_blocks(x), mask, ids_restore

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.forward_encoder(x)[0][:, 0]

    def set_attention_capture(self, enabled: bool, layers: list[int] | None = None) -> None:
        """Turn attention-weight capture on/off for the given layers (all by default)."""
        for index, block in enumerate(self.blocks):
            block.attn.capture = enabled and (layers is None or index in layers)
            if not block.attn.capture:
                block.attn.attention_weights = None

    def set_fused_attention(self, fused: bool) -> None:
        """SDPA (True) or the explicit softmax(QK^T)V (False) in every attention layer, decoders included."""
        for module in self.modules():
            if isinstance(getattr(module, "fused", None), bool):  # Attention, stp's CrossAttention
                module.fused = fused


# timm-style sizes: (embed_dim, depth, num_heads)
VIT_SIZES: dict[str, tuple[int, int, int]] = {
    "tiny": (192, 12, 3),
    "small": (384, 12, 6),
    "base": (768, 12, 12),
    "large": (1024, 24, 16),
    "huge": (1280, 32, 16),
}

# Heads are not visible in tensor shapes; the standard sizes fix them by width.
HEADS_BY_WIDTH = {dim: heads for dim, _, heads in VIT_SIZES.values()}


OBJECTIVE = register_objective(Objective("vit", VisionTransformer))  # the bare encoder (timm's `vit_*` names)
