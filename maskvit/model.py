"""MaskViT: masked visual modeling of VQ tokens with spatial and spatiotemporal window attention.

Token stem: codebook embedding with its own [MASK] id = K, plus learned space + time position
embeddings (and, by config, a linear projection of each frame's action added to its tokens).
Trunk: the SAME `Block` as the encoder of stp/models/vit.py, arranged as the paper's blocks: a
spatial-window layer (1 x h x w) followed by a spatiotemporal-window layer (T x 4 x 4). Windows are
plain reshapes (no padding, no shift); each layer adds a Swin-style relative position bias (one
table per window shape) as the additive `attn_bias` of its Block. Head: LayerNorm + linear to K.

Training objective (forward): context frames (the first `context_frames`, plus the last one with
goal conditioning) are never masked; per video r ~ U[0.5, 1) and floor(r * N_future) future tokens
become [MASK]; cross-entropy on the masked positions only.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch.utils.checkpoint import checkpoint

from maskvit.decode import autoregressive_decode, iterative_decode
from stp.models.vit import Block, LayerNorm
from stp.errors import CheckpointError
from stp.io import atomic_write


@dataclass
class MaskViTConfig:
    codebook_size: int = 1024  # K; [MASK] is id K
    frames: int = 16  # T
    grid: int = 16  # h = w tokens per frame side
    embed_dim: int = 256
    depth: int = 4  # MaskViT blocks, each = spatial layer + spatiotemporal layer
    num_heads: int = 4
    mlp_ratio: float = 4.0
    spatial_window: tuple[int, int, int] = (1, 16, 16)
    spatiotemporal_window: tuple[int, int, int] = (16, 4, 4)
    attention: str = "window"  # "window" or "full" (every layer attends over the whole clip; for the benchmark)
    context_frames: int = 1
    goal_conditioned: bool = False  # the last frame is context too
    action_dim: int = 0  # 0: no action conditioning
    mask_ratio_min: float = 0.5
    mask_ratio_max: float = 1.0
    grad_checkpointing: bool = False  # recompute each block's activations in backward (the paper's full-attention runs, Table 2b)

    def validate(self) -> None:
        if self.attention not in ("window", "full"):
            raise ValueError(f"attention must be 'window' or 'full', got {self.attention!r}")
        for name in ("spatial_window", "spatiotemporal_window"):
            window = getattr(self, name)
            shape = (self.frames, self.grid, self.grid)
            if len(window) != 3 or any(s % w for s, w in zip(shape, window)):
                raise ValueError(f"{name}={tuple(window)} does not tile a {shape} token video exactly")
        if not 0 <= self.context_frames < self.frames:
            raise ValueError(f"context_frames={self.context_frames} must be in [0, frames={self.frames})")
        if not 0 < self.mask_ratio_min <= self.mask_ratio_max <= 1:
            raise ValueError(f"mask ratios must satisfy 0 < min <= max <= 1, got {self.mask_ratio_min}, {self.mask_ratio_max}")

    @property
    def mask_id(self) -> int:
        return self.codebook_size


# --------------------------------------------------------------------------------------------
# Windows
# --------------------------------------------------------------------------------------------
def window_partition(x: torch.Tensor, window: tuple[int, int, int]) -> torch.Tensor:
    """(B, T, H, W, D) -> (B * nW, wt * wh * ww, D): non-overlapping windows by reshaping."""
    B, T, H, W, D = x.shape
    wt, wh, ww = window
    x = x.reshape(B, T // wt, wt, H // wh, wh, W // ww, ww, D)
    return x.permute(0, 1, 3, 5, 2, 4, 6, 7).reshape(-1, wt * wh * ww, D)


def window_reverse(windows: torch.Tensor, window: tuple[int, int, int], shape: tuple[int, int, int, int]) -> torch.Tensor:
    """Inverse of `window_partition` back to (B, T, H, W, D)."""
    B, T, H, W = shape
    wt, wh, ww = window
    x = windows.reshape(B, T // wt, H // wh, W // ww, wt, wh, ww, -1)
    return x.permute(0, 1, 4, 2, 5, 3, 6, 7).reshape(B, T, H, W, -1)


def relative_position_index(window: tuple[int, int, int], table_window: tuple[int, int, int]) -> torch.Tensor:
    """(N, N) index into a (2wt-1)(2wh-1)(2ww-1) bias table (Swin), for a window no larger than the table's."""
    coords = torch.stack(torch.meshgrid(*[torch.arange(s) for s in window], indexing="ij")).flatten(1)  # (3, N)
    rel = (coords[:, :, None] - coords[:, None, :]).permute(1, 2, 0)  # (N, N, 3)
    rel = rel + torch.tensor([s - 1 for s in table_window])
    sizes = [2 * s - 1 for s in table_window]
    return rel[..., 0] * sizes[1] * sizes[2] + rel[..., 1] * sizes[2] + rel[..., 2]


class WindowLayer(nn.Module):
    """One transformer layer (a shared `Block`) with attention restricted to windows of `window`."""

    def __init__(self, dim: int, num_heads: int, mlp_ratio: float, window: tuple[int, int, int]):
        super().__init__()
        self.window = tuple(window)
        self.num_heads = num_heads
        self.block = Block(dim, num_heads, mlp_ratio, qkv_bias=True)
        self.relative_position_bias_table = nn.Parameter(torch.zeros(math.prod(2 * s - 1 for s in window), num_heads))
        nn.init.trunc_normal_(self.relative_position_bias_table, std=0.02)
        self._index: dict[tuple[int, int, int], torch.Tensor] = {}

    def effective_window(self, T: int) -> tuple[int, int, int]:
        # A clip shorter than the window in time (e.g. one frame for the encoder) uses wt = T.
        return (min(self.window[0], T), self.window[1], self.window[2])

    def attn_bias(self, window: tuple[int, int, int]) -> torch.Tensor:
        if window not in self._index:
            self._index[window] = relative_position_index(window, self.window)
        index = self._index[window].to(self.relative_position_bias_table.device)
        return self.relative_position_bias_table[index].permute(2, 0, 1).unsqueeze(0)  # (1, heads, N, N)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, T, H, W, D = x.shape
        window = self.effective_window(T)
        if T % window[0] or H % window[1] or W % window[2]:
            raise ValueError(f"window {window} does not tile a {(T, H, W)} token video")
        windows = self.block(window_partition(x, window), attn_bias=self.attn_bias(window).to(x.dtype))
        return window_reverse(windows, window, (B, T, H, W))


class MaskViTBlock(nn.Module):
    """The paper's block: spatial-window layer then spatiotemporal-window layer."""

    def __init__(self, cfg: MaskViTConfig):
        super().__init__()
        full = (cfg.frames, cfg.grid, cfg.grid)
        spatial = full if cfg.attention == "full" else tuple(cfg.spatial_window)
        spatiotemporal = full if cfg.attention == "full" else tuple(cfg.spatiotemporal_window)
        self.spatial = WindowLayer(cfg.embed_dim, cfg.num_heads, cfg.mlp_ratio, spatial)
        self.spatiotemporal = WindowLayer(cfg.embed_dim, cfg.num_heads, cfg.mlp_ratio, spatiotemporal)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.spatiotemporal(self.spatial(x))


# --------------------------------------------------------------------------------------------
# Model
# --------------------------------------------------------------------------------------------
class MaskViT(nn.Module):
    objective = "maskvit"
    model_name = "maskvit"  # what stp.checkpoint.save_checkpoint records (the loop's checkpoints)

    def __init__(self, cfg: MaskViTConfig):
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        D = cfg.embed_dim
        self.token_embed = nn.Embedding(cfg.codebook_size + 1, D)
        self.pos_embed_space = nn.Parameter(torch.zeros(1, 1, cfg.grid, cfg.grid, D))
        self.pos_embed_time = nn.Parameter(torch.zeros(1, cfg.frames, 1, 1, D))
        self.action_embed = nn.Linear(cfg.action_dim, D) if cfg.action_dim > 0 else None
        self.blocks = nn.ModuleList(MaskViTBlock(cfg) for _ in range(cfg.depth))
        self.norm = LayerNorm(D)
        self.head = nn.Linear(D, cfg.codebook_size)
        for p in (self.pos_embed_space, self.pos_embed_time):
            nn.init.trunc_normal_(p, std=0.02)
        nn.init.trunc_normal_(self.token_embed.weight, std=0.02)
        self.apply(self._init_linear)

    @staticmethod
    def _init_linear(m: nn.Module) -> None:
        if isinstance(m, nn.Linear):
            nn.init.trunc_normal_(m.weight, std=0.02)
            if m.bias is not None:
                nn.init.zeros_(m.bias)

    @property
    def mask_id(self) -> int:
        return self.cfg.mask_id

    @property
    def model_kwargs(self) -> dict:
        return asdict(self.cfg)

    def context_mask(self, T: int | None = None, device=None) -> torch.Tensor:
        """(T,) bool: frames given as context (never masked, never predicted)."""
        T = T or self.cfg.frames
        ctx = torch.zeros(T, dtype=torch.bool, device=device)
        ctx[: self.cfg.context_frames] = True
        if self.cfg.goal_conditioned:
            ctx[-1] = True
        return ctx

    def features(self, tokens: torch.Tensor, actions: torch.Tensor | None = None) -> torch.Tensor:
        """(B, T, h, w) ids (with [MASK]) -> (B, T, h, w, D) trunk output after the final norm."""
        B, T, H, W = tokens.shape
        if tokens.min() < 0 or tokens.max() > self.cfg.codebook_size:
            raise ValueError(f"token ids must lie in [0, {self.cfg.codebook_size}] ([MASK] = {self.cfg.codebook_size})")
        x = self.token_embed(tokens) + self.pos_embed_space + self.pos_embed_time[:, :T]
        if self.action_embed is not None:
            if actions is None:
                raise ValueError("this MaskViT is action-conditioned (action_dim > 0): pass actions (B, T, action_dim)")
            x = x + self.action_embed(actions[:, :T].to(x.dtype))[:, :, None, None, :]
        for block in self.blocks:
            if self.cfg.grad_checkpointing and self.training and torch.is_grad_enabled():
                x = checkpoint(block, x, use_reentrant=False)
            else:
                x = block(x)
        return self.norm(x)

    def logits(self, tokens: torch.Tensor, actions: torch.Tensor | None = None) -> torch.Tensor:
        """(B, T, h, w) -> (B, T, h, w, K)."""
        return self.head(self.features(tokens, actions))

    def random_mask(self, tokens: torch.Tensor, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """MaskViT's variable masking: returns (mask (B, T*h*w) bool, ratio r (B,))."""
        B, T, H, W = tokens.shape
        future = (~self.context_mask(T, tokens.device))[:, None].expand(T, H * W).reshape(-1)  # (N,)
        n_future = int(future.sum())
        lo, hi = self.cfg.mask_ratio_min, self.cfg.mask_ratio_max
        r = lo + (hi - lo) * torch.rand(B, generator=generator, device=tokens.device)
        n_mask = torch.floor(r * n_future).long()
        noise = torch.rand(B, T * H * W, generator=generator, device=tokens.device)
        noise = noise.masked_fill(~future, 2.0)  # context positions rank last: never masked
        ranks = noise.argsort(-1).argsort(-1)
        return ranks < n_mask[:, None], r

    def loss(self, logits: torch.Tensor, targets: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Cross-entropy over masked positions only. logits (B, N, K), targets (B, N), mask (B, N)."""
        return F.cross_entropy(logits[mask].float(), targets[mask])

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        tokens = batch["tokens"].long()
        B, T, H, W = tokens.shape
        mask, r = self.random_mask(tokens)
        inputs = tokens.reshape(B, -1).masked_fill(mask, self.mask_id).reshape(B, T, H, W)
        logits = self.logits(inputs, batch.get("actions")).reshape(B, T * H * W, -1)
        targets = tokens.reshape(B, -1)
        loss = self.loss(logits, targets, mask)
        with torch.no_grad():
            acc = (logits[mask].argmax(-1) == targets[mask]).float().mean()
        return {"loss": loss, "masked_acc": acc, "mask_ratio": r.mean()}

    # ---------------------------------------------------------------- prediction
    def _masked_video(self, tokens: torch.Tensor) -> torch.Tensor:
        """Replace every non-context frame of (B, T, h, w) tokens by [MASK]."""
        future = ~self.context_mask(tokens.shape[1], tokens.device)
        out = tokens.clone()
        out[:, future] = self.mask_id
        return out

    @torch.no_grad()
    def predict(
        self,
        tokens: torch.Tensor,
        actions: torch.Tensor | None = None,
        method: str = "iterative",
        steps: int = 12,
        schedule: str = "cosine",
        temperature: float = 4.5,
        top_p: float = 1.0,
        generator: torch.Generator | None = None,
        sample_temperature: float = 1.0,
    ) -> tuple[torch.Tensor, dict]:
        """Predict the non-context frames of `tokens` (B, T, h, w); context frames are read, the rest ignored.

        `temperature` scales the Gumbel noise on confidences; `sample_temperature` the token draw
        (0: argmax ids; with temperature 0 too, the prediction is deterministic)."""
        B, T, H, W = tokens.shape
        start = self._masked_video(tokens).reshape(B, -1)

        def logits_fn(flat: torch.Tensor) -> torch.Tensor:
            return self.logits(flat.reshape(B, T, H, W), actions).reshape(B, T * H * W, -1)

        if method == "iterative":
            out, info = iterative_decode(logits_fn, start, self.mask_id, steps, schedule, temperature, sample_temperature, top_p, generator)
        elif method == "autoregressive":
            out, info = autoregressive_decode(logits_fn, start, self.mask_id, sample_temperature, top_p, generator)
        else:
            raise ValueError(f"unknown decoding method {method!r}; expected 'iterative' or 'autoregressive'")
        return out.reshape(B, T, H, W), info


# --------------------------------------------------------------------------------------------
# Checkpoints and the frozen-encoder view
# --------------------------------------------------------------------------------------------
CHECKPOINT_FORMAT = "maskvit"


def save_maskvit(path: str | Path, model: MaskViT, tokenizer) -> None:
    """One safetensors file: `model.*` and `tokenizer.*` tensors, configs as JSON metadata. Atomic."""
    from safetensors.torch import save_file

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {f"model.{k}": v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    tensors.update({f"tokenizer.{k}": v.detach().cpu().contiguous() for k, v in tokenizer.state_dict().items()})
    metadata = {
        "format": CHECKPOINT_FORMAT,
        "model_config": json.dumps(asdict(model.cfg)),
        "tokenizer_config": json.dumps(asdict(tokenizer.cfg)),
    }
    with atomic_write(path) as tmp:
        save_file(tensors, str(tmp), metadata=metadata)


def is_maskvit_checkpoint(path: str | Path) -> bool:
    from safetensors import safe_open

    try:
        with safe_open(str(path), "pt") as f:
            return (f.metadata() or {}).get("format") == CHECKPOINT_FORMAT
    except Exception:
        return False


def load_maskvit(path: str | Path):
    """-> (MaskViT, VQTokenizer), both in eval mode."""
    from safetensors import safe_open

    from maskvit.tokenizer import TokenizerConfig, VQTokenizer
    from stp.config import from_dict

    if not Path(path).is_file():
        raise CheckpointError(f"{path}: no such MaskViT checkpoint file" if not Path(path).exists() else
                              f"{path} is a folder, not a MaskViT checkpoint (a .safetensors file)")
    if not is_maskvit_checkpoint(path):
        raise CheckpointError(f"{path}: not a MaskViT checkpoint (expected the .safetensors file of `stp maskvit train`, "
                              "with metadata format='maskvit')")
    with safe_open(str(path), "pt") as f:
        meta = f.metadata()
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    model = MaskViT(from_dict(MaskViTConfig, json.loads(meta["model_config"]), f"{path} model_config"))
    tokenizer = VQTokenizer(from_dict(TokenizerConfig, json.loads(meta["tokenizer_config"]), f"{path} tokenizer_config"))
    model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
    tokenizer.load_state_dict({k[10:]: v for k, v in tensors.items() if k.startswith("tokenizer.")})
    return model.eval(), tokenizer.eval()


@dataclass
class ReadoutConfig:
    """What the frozen-encoder view of a MaskViT reads out (recorded in the encoder's name and fingerprint).

    Default (issue 17): the frame is the context frame of a whole training-shaped clip (the other
    frames [MASK], zero actions), the trunk runs `block` of its blocks, and the context frame's
    tokens, layer-normalised without affine weights, are pooled: the positions and the window
    shapes the model was trained on, at an intermediate depth (the last blocks specialise in
    predicting masked tokens). `pool: spatial` keeps the layout (a pool_grid x pool_grid average
    pool, concatenated). `clip: false, block: 0 (= all), pool: mean` is the earlier read-out: the
    frame alone through every block, the final norm, mean-pooled.
    """

    block: int = -1  # MaskViT blocks run before the read-out; -1: ceil(depth / 2); 0: all (then the final norm)
    pool: str = "mean"  # "mean" over the frame's tokens, or "spatial" (pool_grid x pool_grid average pool, concatenated)
    pool_grid: int = 2
    clip: bool = True  # the frame as the context of a [MASK]ed training-length clip (False: the frame alone)

    def blocks_run(self, depth: int) -> int:
        return math.ceil(depth / 2) if self.block == -1 else depth if self.block == 0 else self.block

    def validate(self, depth: int, grid: int) -> None:
        if self.pool not in ("mean", "spatial"):
            raise ValueError(f"readout.pool must be 'mean' or 'spatial', got {self.pool!r}")
        if not (self.block == -1 or 0 <= self.block <= depth):
            raise ValueError(f"readout.block must be -1, 0 or in [1, depth={depth}], got {self.block}")
        if self.pool == "spatial" and (self.pool_grid < 1 or grid % self.pool_grid):
            raise ValueError(f"readout.pool_grid {self.pool_grid} must divide the token grid {grid}")

    def tag(self, depth: int) -> str:
        pool = f"spatial{self.pool_grid}" if self.pool == "spatial" else "mean"
        return f"{'clip' if self.clip else 'frame'}-block{self.blocks_run(depth)}of{depth}-{pool}"


class MaskViTBackbone(nn.Module):
    """Frozen MaskViT trunk as a representation: frame -> codes -> token stem -> trunk -> pooled features.

    Wrapped by `stp.encoder.Encoder` (preprocessing, freezing, fingerprint), so it has the same
    interface as the ViT encoders; what it reads out is `ReadoutConfig`. Inputs are normalised with
    mean = std = 0.5, which maps [0, 1] pixels to the tokenizer's [-1, 1] range. It stays in eval
    mode: in training mode the VQ codebook's EMA would update.
    """

    mean = (0.5, 0.5, 0.5)
    std = (0.5, 0.5, 0.5)

    def __init__(self, model: MaskViT, tokenizer, readout: ReadoutConfig | None = None):
        super().__init__()
        self.model = model
        self.tokenizer = tokenizer
        self.readout = readout or ReadoutConfig()
        self.readout.validate(model.cfg.depth, model.cfg.grid)
        self.depth = self.readout.blocks_run(model.cfg.depth)
        D = model.cfg.embed_dim
        self.embed_dim = D * self.readout.pool_grid**2 if self.readout.pool == "spatial" else D
        self.image_size = tokenizer.cfg.image_size
        # in the state dict, so that the embedding-cache fingerprint (weights + this) tells read-outs apart
        r = self.readout
        self.register_buffer("readout_code", torch.tensor([self.depth, r.pool == "spatial", r.pool_grid, r.clip]))
        self.requires_grad_(False)
        self.train(False)

    def train(self, mode: bool = True) -> "MaskViTBackbone":
        return super().train(False)

    # Attention read-out for eval.attention: the spatial-window layers attend over the whole frame.
    has_cls_token = False

    @property
    def grid_size(self) -> tuple[int, int]:
        return (self.model.cfg.grid, self.model.cfg.grid)

    @property
    def blocks(self) -> list[nn.Module]:
        """The shared `Block` of each spatial-window (1 x h x w) layer that the read-out runs."""
        return [block.spatial.block for block in self.model.blocks[: self.depth]]

    def set_attention_capture(self, enabled: bool, layers: list[int] | None = None) -> None:
        for index, block in enumerate(self.blocks):
            block.attn.capture = enabled and (layers is None or index in layers)
            if not block.attn.capture:
                block.attn.attention_weights = None

    @torch.no_grad()
    def forward(self, images: torch.Tensor) -> torch.Tensor:
        cfg = self.model.cfg
        codes = self.tokenizer.encode(images)[:, None]  # (B, 1, h, w)
        B = codes.shape[0]
        T = cfg.frames if self.readout.clip else 1
        tokens = torch.cat([codes, codes.new_full((B, T - 1, *codes.shape[-2:]), self.model.mask_id)], dim=1)
        x = self.model.token_embed(tokens) + self.model.pos_embed_space + self.model.pos_embed_time[:, :T]
        if self.model.action_embed is not None:  # no action: zero actions
            x = x + self.model.action_embed(images.new_zeros(B, T, cfg.action_dim))[:, :, None, None, :]
        for block in self.model.blocks[: self.depth]:
            x = block(x)
        for layer in self.blocks:  # captured spatial attention: the context frame's window of each clip
            if layer.attn.attention_weights is not None:
                layer.attn.attention_weights = layer.attn.attention_weights[::T]
        x = x[:, 0]  # the context frame's tokens (B, h, w, D)
        x = self.model.norm(x) if self.depth == cfg.depth else F.layer_norm(x, x.shape[-1:])
        if self.readout.pool == "mean":
            return x.mean(dim=(1, 2))
        return F.adaptive_avg_pool2d(x.permute(0, 3, 1, 2), self.readout.pool_grid).flatten(1)


def encoder_from_checkpoint(path: str | Path, readout: ReadoutConfig | None = None):
    """The frozen `stp.encoder.Encoder` of a MaskViT checkpoint (what `load_encoder` returns for one);
    `readout` defaults to `ReadoutConfig()`, and its tag is part of the encoder's name."""
    from stp.encoder import Encoder

    model, tokenizer = load_maskvit(path)
    backbone = MaskViTBackbone(model, tokenizer, readout)
    return Encoder(backbone, backbone.image_size, backbone.mean, backbone.std,
                   name=f"maskvit:{Path(path).stem}:{backbone.readout.tag(model.cfg.depth)}", source=str(path),
                   embed_dim=backbone.embed_dim)
