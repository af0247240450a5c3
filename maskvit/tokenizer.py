"""Per-frame VQ tokenizer (VQ-GAN style, small enough for a CPU).

Each frame (3, H, W) in [-1, 1] becomes an (H/f) x (W/f) grid of codebook indices; the CPU
profile uses 64x64 frames and f = 4, i.e. 16x16 codes per frame as in the MaskViT paper (A.1).
Quantisation is `vector_quantize_pytorch.VectorQuantize`: EMA codebook (updated in training mode
only), k-means initialisation, dead-code replacement, low-dimensional l2-normalised (cosine) codes
(the collapse remedies listed in docs/maskvit.md). Trained with L1 + L2 reconstruction, the
commitment loss, optionally VQ-GAN's perceptual loss (LPIPS, from the torchvision backbone weights
the user supplies, as for the LPIPS metric; nothing is downloaded), and optionally a patch
discriminator (hinge loss) switched on late, since the paper finds GAN loss helps only after
reconstruction has converged. `TokenizerTraining` is that
objective for the one training loop `stp.train.train`: tokenizer and discriminator in one module,
one backward and one optimizer step update both (simultaneous GAN updates).

Tokenising a clip set is cached on disk, keyed by the tokenizer's hash and the data's fingerprint.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch.func import functional_call
from vector_quantize_pytorch import VectorQuantize

from maskvit.frames import to_model_range, to_uint8  # noqa: F401  (the tokenizer's pixel range; re-exported)
from stp.errors import CheckpointError
from stp.io import atomic_write


@dataclass
class TokenizerConfig:
    image_size: int = 64
    channels: tuple[int, ...] = (32, 64, 64)  # one stride-2 downsampling between consecutive entries
    res_blocks: int = 1
    latent_dim: int = 64
    codebook_size: int = 1024
    codebook_dim: int = 16  # low-dimensional codes (projected in/out of latent_dim)
    use_cosine_sim: bool = True
    kmeans_init: bool = True
    ema_decay: float = 0.8
    dead_code_threshold_ratio: float = 0.1  # codes below this share of the mean cluster size are replaced
    commitment_weight: float = 0.25
    l1_weight: float = 1.0
    l2_weight: float = 1.0
    disc_start_step: int = -1  # < 0: no discriminator
    disc_weight: float = 0.1
    # VQ-GAN's perceptual loss: perceptual_weight * LPIPS(recon, frame) (taming: weight 1.0, VGG16).
    # Needs the torchvision backbone's ImageNet state dict (maskvit.metrics.LPIPS_NETS names the file).
    perceptual_weight: float = 0.0
    perceptual_weights: str | None = None
    perceptual_net: str = "vgg"

    @property
    def downsample(self) -> int:
        return 2 ** (len(self.channels) - 1)

    @property
    def grid_size(self) -> int:
        return self.image_size // self.downsample

    def validate(self) -> None:
        if len(self.channels) < 1:
            raise ValueError("tokenizer.channels must list at least one width")
        if self.image_size % self.downsample:
            raise ValueError(f"tokenizer.image_size={self.image_size} is not divisible by the downsampling {self.downsample}")
        if self.perceptual_weight < 0 or (self.perceptual_weight > 0 and not self.perceptual_weights):
            raise ValueError(f"tokenizer.perceptual_weight={self.perceptual_weight} needs tokenizer.perceptual_weights=<torchvision "
                             f"{self.perceptual_net} state dict> (and must be >= 0)")


class ResBlock(nn.Module):
    def __init__(self, channels: int):
        super().__init__()
        self.norm1 = nn.GroupNorm(min(32, channels // 4), channels)
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)
        self.norm2 = nn.GroupNorm(min(32, channels // 4), channels)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.conv1(F.silu(self.norm1(x)))
        return x + self.conv2(F.silu(self.norm2(h)))


class ConvEncoder(nn.Module):
    def __init__(self, cfg: TokenizerConfig):
        super().__init__()
        ch = cfg.channels
        layers: list[nn.Module] = [nn.Conv2d(3, ch[0], 3, padding=1)]
        for i in range(len(ch)):
            layers += [ResBlock(ch[i]) for _ in range(cfg.res_blocks)]
            if i + 1 < len(ch):
                layers.append(nn.Conv2d(ch[i], ch[i + 1], 4, stride=2, padding=1))
        layers += [nn.GroupNorm(min(32, ch[-1] // 4), ch[-1]), nn.SiLU(), nn.Conv2d(ch[-1], cfg.latent_dim, 1)]
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class Decoder(nn.Module):
    def __init__(self, cfg: TokenizerConfig):
        super().__init__()
        ch = cfg.channels[::-1]
        layers: list[nn.Module] = [nn.Conv2d(cfg.latent_dim, ch[0], 3, padding=1)]
        for i in range(len(ch)):
            layers += [ResBlock(ch[i]) for _ in range(cfg.res_blocks)]
            if i + 1 < len(ch):
                layers.append(nn.ConvTranspose2d(ch[i], ch[i + 1], 4, stride=2, padding=1))
        layers += [nn.GroupNorm(min(32, ch[-1] // 4), ch[-1]), nn.SiLU(), nn.Conv2d(ch[-1], 3, 3, padding=1)]
        self.net = nn.Sequential(*layers)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(z)


class PatchDiscriminator(nn.Module):
    """PatchGAN discriminator (pix2pix / VQ-GAN), one logit per receptive-field patch."""

    def __init__(self, channels: int = 32, layers: int = 3):
        super().__init__()
        mods: list[nn.Module] = [nn.Conv2d(3, channels, 4, 2, 1), nn.LeakyReLU(0.2)]
        c = channels
        for _ in range(1, layers):
            mods += [nn.Conv2d(c, c * 2, 4, 2, 1), nn.GroupNorm(8, c * 2), nn.LeakyReLU(0.2)]
            c *= 2
        mods.append(nn.Conv2d(c, 1, 3, 1, 1))
        self.net = nn.Sequential(*mods)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class VQTokenizer(nn.Module):
    """Frames in [-1, 1] <-> (h, w) grids of code indices in [0, codebook_size)."""

    def __init__(self, cfg: TokenizerConfig):
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        self.encoder = ConvEncoder(cfg)
        self.decoder = Decoder(cfg)
        self.quantizer = VectorQuantize(
            dim=cfg.latent_dim,
            codebook_size=cfg.codebook_size,
            codebook_dim=cfg.codebook_dim,
            decay=cfg.ema_decay,
            kmeans_init=cfg.kmeans_init,
            kmeans_iters=10,
            use_cosine_sim=cfg.use_cosine_sim,
            dead_code_threshold_ratio=cfg.dead_code_threshold_ratio,
            commitment_weight=cfg.commitment_weight,
            accept_image_fmap=True,
        )

    @property
    def codebook_size(self) -> int:
        return self.cfg.codebook_size

    @property
    def grid_size(self) -> int:
        return self.cfg.grid_size

    def quantize(self, frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        z = self.encoder(frames)
        zq, indices, commit = self.quantizer(z)
        return zq, indices, commit.sum()

    @torch.no_grad()
    def encode(self, frames: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) in [-1, 1] -> (B, h, w) long indices. Never updates the codebook."""
        if not bool(self.quantizer._codebook.initted):
            raise RuntimeError("the tokenizer's codebook is not initialised yet (k-means runs on the first training batch): train it first")
        training = self.training
        self.eval()
        _, indices, _ = self.quantize(frames)
        self.train(training)
        return indices.long()

    def decode(self, indices: torch.Tensor) -> torch.Tensor:
        """(B, h, w) indices -> (B, 3, H, W) frames in roughly [-1, 1]."""
        zq = self.quantizer.get_output_from_indices(indices)  # (B, latent, h, w) (accept_image_fmap layout)
        return self.decoder(zq)

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Reconstruction + commitment loss on `batch["frames"]` ((B, 3, H, W) or (B, T, 3, H, W)),
        with the reconstruction and the codes (non-scalar: `TokenizerTraining` is what the loop runs)."""
        frames = batch["frames"]
        if frames.ndim == 5:
            frames = frames.flatten(0, 1)
        zq, indices, commit = self.quantize(frames)
        recon = self.decoder(zq)
        l1 = (recon - frames).abs().mean()
        l2 = F.mse_loss(recon, frames)
        loss = self.cfg.l1_weight * l1 + self.cfg.l2_weight * l2 + commit
        with torch.no_grad():
            psnr = 10 * math.log10(4.0) - 10 * torch.log10(F.mse_loss(recon.clamp(-1, 1), frames))
        return {"loss": loss, "l1": l1.detach(), "l2": l2.detach(), "commit": commit.detach(), "psnr": psnr,
                "recon": recon, "indices": indices}

    def fingerprint(self) -> str:
        """Hash of config and weights: the cache key of tokenised data."""
        h = hashlib.sha256(json.dumps(asdict(self.cfg), sort_keys=True).encode())
        for name, tensor in sorted(self.state_dict().items()):
            h.update(name.encode())
            h.update(tensor.detach().cpu().contiguous().numpy().tobytes())
        return h.hexdigest()[:16]


def data_fingerprint(clips: torch.Tensor) -> str:
    """Fingerprint of a clip tensor (content hash)."""
    h = hashlib.sha256(str(tuple(clips.shape)).encode() + str(clips.dtype).encode())
    h.update(clips.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


@torch.no_grad()
def tokenize_clips(
    tokenizer: VQTokenizer,
    clips: torch.Tensor,
    cache_dir: str | Path | None = None,
    fingerprint: str | None = None,
    batch_size: int = 64,
) -> torch.Tensor:
    """(N, T, 3, H, W) clips in [-1, 1] -> (N, T, h, w) long codes, cached under cache_dir.

    The cache file is named by the tokenizer hash and the data fingerprint (content hash unless
    given), so a retrained tokenizer or changed data never reads stale tokens. Written atomically.
    """
    path = None
    if cache_dir is not None:
        key = f"{tokenizer.fingerprint()}-{fingerprint or data_fingerprint(clips)}"
        path = Path(cache_dir) / f"tokens-{key}.pt"
        if path.is_file():
            try:
                return torch.load(path, map_location="cpu", weights_only=True)
            except Exception:  # a damaged cache file (tensors only, never unpickled): tokenise again
                path.unlink(missing_ok=True)
    flat = clips.flatten(0, 1)
    codes = torch.cat([tokenizer.encode(flat[i : i + batch_size]) for i in range(0, len(flat), batch_size)])
    codes = codes.reshape(*clips.shape[:2], *codes.shape[-2:])
    if path is not None:
        with atomic_write(path) as tmp:
            torch.save(codes, tmp)
    return codes


def hinge_d_loss(real_logits: torch.Tensor, fake_logits: torch.Tensor) -> torch.Tensor:
    return 0.5 * (F.relu(1 - real_logits).mean() + F.relu(1 + fake_logits).mean())


class FrameDataset(torch.utils.data.Dataset):
    """Single frames (N, 3, H, W) in [-1, 1] as `{"frames": (3, H, W)}` samples for the training loop."""

    def __init__(self, frames: torch.Tensor):
        self.frames = frames

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {"frames": self.frames[i]}


class TokenizerTraining(nn.Module):
    """The tokenizer's objective for `stp.train.train`: one graph, one backward, one optimizer step.

    loss = reconstruction + commitment
           + perceptual_weight * LPIPS(recon, frames).mean()   (frozen LPIPS, eval mode; if weighted)
           + w * (-D(recon).mean()), D's parameters detached: reaches the tokenizer only
           + [w > 0] * hinge(D(frames), D(recon.detach())): reaches the discriminator only
    with w = disc_weight from `disc_start_step` on (the loop's `set_step`) and 0 before, when the
    discriminator is not trained either. Both terms are computed at every step (weight 0 before the
    start), so the graph and the logged keys never change. `code_usage` / `perplexity` are over the
    codes of the last `usage_window` training steps (step_tokenizer: one epoch), kept in a buffer
    so that a resumed run logs what the uninterrupted one does.
    """

    objective = "maskvit_tokenizer"
    model_name = "maskvit_tokenizer"  # what stp.checkpoint.save_checkpoint records (the loop's checkpoints)

    def __init__(self, tokenizer: VQTokenizer, usage_window: int = 1):
        super().__init__()
        self.tokenizer = tokenizer
        cfg = tokenizer.cfg
        self.discriminator = PatchDiscriminator() if cfg.disc_start_step >= 0 else None
        self.perceptual = None
        if cfg.perceptual_weight > 0:
            from maskvit.metrics import load_lpips

            self.perceptual = load_lpips(cfg.perceptual_weights, cfg.perceptual_net).requires_grad_(False)
        self.register_buffer("window_counts", torch.zeros(usage_window, cfg.codebook_size, dtype=torch.long))
        self.step = 0

    @property
    def model_kwargs(self) -> dict:
        return {"tokenizer": asdict(self.tokenizer.cfg), "usage_window": len(self.window_counts)}

    def train(self, mode: bool = True) -> "TokenizerTraining":
        super().train(mode)
        if self.perceptual is not None:  # a fixed metric: no dropout
            self.perceptual.eval()
        return self

    def set_step(self, step: int) -> None:
        """The optimizer step of the next batches; a new step starts a fresh usage-window slot."""
        if step != self.step:
            self.window_counts[step % len(self.window_counts)] = 0
        self.step = step

    def adversarial_weight(self) -> float:
        cfg = self.tokenizer.cfg
        return cfg.disc_weight if self.discriminator is not None and self.step >= cfg.disc_start_step else 0.0

    def code_usage(self) -> dict[str, torch.Tensor]:
        """Fraction of codes used and codebook perplexity over the usage window."""
        counts = self.window_counts.sum(0).float()
        p = counts / counts.sum().clamp(min=1)
        entropy = -(p * p.clamp(min=1e-12).log()).sum()
        return {"code_usage": (counts > 0).float().mean(), "perplexity": entropy.exp()}

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        frames = batch["frames"]
        if frames.ndim == 5:
            frames = frames.flatten(0, 1)
        out = self.tokenizer({"frames": frames})
        recon, indices = out.pop("recon"), out.pop("indices")
        if self.training:
            slot = self.step % len(self.window_counts)
            self.window_counts[slot] += torch.bincount(indices.flatten(), minlength=self.tokenizer.codebook_size)
        out.update(self.code_usage())
        if self.perceptual is not None:
            perceptual = self.perceptual(recon, frames).mean()
            out["loss"] = out["loss"] + self.tokenizer.cfg.perceptual_weight * perceptual
            out["perceptual"] = perceptual.detach()
        if self.discriminator is not None:
            weight = self.adversarial_weight()
            frozen = {name: p.detach() for name, p in self.discriminator.named_parameters()}
            g_loss = -functional_call(self.discriminator, frozen, (recon,)).mean()
            d_loss = hinge_d_loss(self.discriminator(frames), self.discriminator(recon.detach()))
            out["loss"] = out["loss"] + weight * g_loss + float(weight > 0) * d_loss
            out.update(g_loss=g_loss.detach(), d_loss=d_loss.detach(), adv_weight=torch.tensor(weight))
        return out


TOKENIZER_FORMAT = "maskvit_tokenizer"


def save_tokenizer(tokenizer: VQTokenizer, path: str | Path) -> None:
    """One safetensors file: the tensors, the config as JSON metadata (a data file, never a pickle). Atomic."""
    from safetensors.torch import save_file

    tensors = {k: v.detach().cpu().contiguous() for k, v in tokenizer.state_dict().items()}
    with atomic_write(path) as tmp:
        save_file(tensors, str(tmp), metadata={"format": TOKENIZER_FORMAT, "config": json.dumps(asdict(tokenizer.cfg))})


def load_tokenizer(path: str | Path) -> VQTokenizer:
    """The tokenizer of save_tokenizer's file. A pickled tokenizer.pt of an older version is refused, unread."""
    from safetensors import SafetensorError, safe_open

    from stp.config import from_dict

    path = Path(path)
    if path.suffix != ".safetensors":
        raise CheckpointError(f"{path}: not a MaskViT tokenizer file (.safetensors); pickled tokenizer files (.pt, older "
                              "versions) are never loaded because unpickling runs code: retrain it with `stp maskvit tokenizer`")
    try:
        with safe_open(str(path), "pt") as handle:
            meta = handle.metadata() or {}
            tensors = {k: handle.get_tensor(k) for k in handle.keys()}
    except (SafetensorError, OSError) as error:
        raise CheckpointError(f"{path}: cannot read the tokenizer (truncated or corrupt?): {error}") from None
    if meta.get("format") != TOKENIZER_FORMAT:
        raise CheckpointError(f"{path}: not a MaskViT tokenizer file (expected metadata format={TOKENIZER_FORMAT!r})")
    tokenizer = VQTokenizer(from_dict(TokenizerConfig, json.loads(meta["config"]), str(path)))
    tokenizer.load_state_dict(tensors)
    return tokenizer.eval()


__all__ = [
    "TokenizerConfig",
    "VQTokenizer",
    "PatchDiscriminator",
    "TokenizerTraining",
    "FrameDataset",
    "tokenize_clips",
    "save_tokenizer",
    "load_tokenizer",
    "to_model_range",
    "to_uint8",
    "data_fingerprint",
]

