"""`stp maskvit {videos,tokenizer,train,predict,plan}`: the MaskViT pipeline, one config.

    stp maskvit videos    --config maskvit/cpu   # random-action sim videos (train + held-out), .npz
    stp maskvit tokenizer --config maskvit/cpu   # frames -> stp.train loop (run_dir/tokenizer/) -> run_dir/tokenizer.pt
    stp maskvit train     --config maskvit/cpu   # tokens (cached) -> stp.train loop -> run_dir/maskvit.safetensors
    stp maskvit predict   --config maskvit/cpu   # held-out videos: GIF + PNG strips, PSNR/SSIM (+ LPIPS/FVD from your weight files) vs copy-last-frame
    stp maskvit plan      --config maskvit/cpu   # CEM visual MPC vs a random policy, results JSONL

Every step reads its inputs from run_dir and skips work whose output exists (rerun = resume).
Frame source: the random-action videos of `videos` (.npz), or any `stp.data` source (`data:` block,
e.g. LeRobot demos) by setting `frames_from: data`.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from maskvit.model import MaskViT, MaskViTConfig, load_maskvit, save_maskvit
from maskvit.metrics import LPIPS_NETS, fvd, i3d_features, i3d_frames, load_i3d, load_lpips, lpips_distance, psnr_ssim
from maskvit.sim import VideoConfig, videos_or_collect
from maskvit.tokenizer import (
    FrameDataset, TokenizerConfig, TokenizerTraining, VQTokenizer, data_fingerprint, load_tokenizer, save_tokenizer, to_model_range,
    to_uint8, tokenize_clips,
)
from stp.config import load_config, save_config
from stp.data import DataConfig
from stp.train import TrainConfig

log = logging.getLogger("maskvit")


@dataclass
class DecodeConfig:
    steps: int = 12
    schedule: str = "cosine"
    temperature: float = 4.5
    top_p: float = 1.0


@dataclass
class PlanConfig:
    """CEM visual MPC (MaskViT Table 6 values in gpu.yaml)."""

    horizon: int = 10
    samples: int = 256
    iterations: int = 3
    elite_fraction: float = 0.05
    beta: float = 0.3  # noise correlation across time
    last_step_weight: float = 10.0
    replan_every: int = 3
    decode_steps: int = 5
    schedule: str = "cosine"  # Table 6
    temperature: float = 0.0  # Gumbel noise while planning; 0 = deterministic predictions, so CEM ranks actions, not noise (Table 5 gives the planning model's RoboNet setting no temperature)
    episode_steps: int = 15  # control steps per episode
    episodes: int = 5
    seed: int = 1000  # episode seeds seed, seed + 1, ...
    init_std: float = 1.0  # initial action std (actions are in [-1, 1])
    policies: list[str] = field(default_factory=lambda: ["maskvit_cem", "oracle_cem", "random"])  # see maskvit.plan.POLICIES
    execute: str = "best"  # "best": the last CEM iteration's best sample (paper, A.2); "mean": the elites' mean
    warm_start: bool = False  # start each replan from the previous plan shifted by replan_every (paper: no)

    def validate(self) -> None:
        if self.execute not in ("best", "mean"):
            raise ValueError(f"plan.execute must be 'best' or 'mean', got {self.execute!r}")


@dataclass
class MetricsConfig:
    """Weight files for LPIPS / FVD in `predict` (nothing is downloaded); unset -> "not computed"."""

    lpips_weights: str | None = None  # torchvision backbone state dict, e.g. alexnet-owt-7be5be79.pth
    lpips_net: str = "alex"  # alex | vgg | squeeze (the lpips package's bundled linear layers)
    i3d_weights: str | None = None  # the I3D TorchScript file i3d_torchscript.pt

    def validate(self) -> None:
        if self.lpips_net not in LPIPS_NETS:
            raise ValueError(f"metrics.lpips_net must be one of {sorted(LPIPS_NETS)}, got {self.lpips_net!r}")


@dataclass
class MaskViTRunConfig:
    run_dir: str = "runs/maskvit_cpu"
    frames_from: str = "videos"  # "videos" (random-action sim videos) or "data" (stp.data sources)
    videos: VideoConfig = field(default_factory=VideoConfig)
    held_out_episodes: int = 8  # evaluation videos, seeds after the training ones
    data: DataConfig | None = None  # frames_from: data -> training clips (e.g. LeRobot demos with with_actions)
    heldout_data: DataConfig | None = None  # frames_from: data -> held-out clips for predict
    tokenizer: TokenizerConfig = field(default_factory=TokenizerConfig)
    tokenizer_train: TrainConfig = field(default_factory=TrainConfig)  # the tokenizer's loop (settings in gpu.yaml)
    model: MaskViTConfig = field(default_factory=MaskViTConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    decode: DecodeConfig = field(default_factory=DecodeConfig)
    plan: PlanConfig = field(default_factory=PlanConfig)
    metrics: MetricsConfig = field(default_factory=MetricsConfig)
    threads: int = 1  # intra-op threads (on a shared 2-core machine one thread is fastest)

    def validate(self) -> None:
        if self.frames_from not in ("videos", "data"):
            raise ValueError(f"frames_from must be 'videos' or 'data', got {self.frames_from!r}")
        if self.frames_from == "data" and self.data is None:
            raise ValueError("frames_from: data needs a data: block (stp.data DataConfig)")
        if self.tokenizer.image_size != self.videos.image_size and self.frames_from == "videos":
            raise ValueError(f"tokenizer.image_size {self.tokenizer.image_size} != videos.image_size {self.videos.image_size}")
        if self.model.codebook_size != self.tokenizer.codebook_size:
            raise ValueError(f"model.codebook_size {self.model.codebook_size} != tokenizer.codebook_size {self.tokenizer.codebook_size}")
        if self.model.grid != self.tokenizer.grid_size:
            raise ValueError(f"model.grid {self.model.grid} != tokenizer grid {self.tokenizer.grid_size} (image_size / downsampling)")
        if self.model.frames > self.videos.frames and self.frames_from == "videos":
            raise ValueError(f"model.frames {self.model.frames} > videos.frames {self.videos.frames}")
        self.tokenizer.validate()
        self.model.validate()
        self.metrics.validate()
        self.plan.validate()


# --------------------------------------------------------------------------------------------
# Frames
# --------------------------------------------------------------------------------------------
def run_path(cfg: MaskViTRunConfig, name: str) -> Path:
    return Path(cfg.run_dir) / name


def clip_tensors(cfg: MaskViTRunConfig, split: str) -> tuple[torch.Tensor, torch.Tensor | None, str]:
    """(clips (N, T, 3, H, W) in [-1, 1], actions (N, T, A) or None, fingerprint) of a split."""
    if cfg.frames_from == "videos":
        first = cfg.videos.seed if split == "train" else cfg.videos.seed + cfg.videos.episodes
        vcfg = cfg.videos if split == "train" else VideoConfig(**{**asdict(cfg.videos), "episodes": cfg.held_out_episodes})
        data = videos_or_collect(run_path(cfg, f"videos_{split}.npz"), vcfg, first_seed=first)
        frames = torch.from_numpy(data["frames"][:, : cfg.model.frames])
        actions = torch.from_numpy(data["actions"][:, : cfg.model.frames])
        return to_model_range(frames), actions, f"videos-{split}-{data_fingerprint(frames)}"
    from stp.data import build_dataset

    source = cfg.data if split == "train" else cfg.heldout_data
    if source is None:
        raise ValueError("frames_from: data needs heldout_data: (a DataConfig of held-out clips) for evaluation")
    data_cfg = replace(source, num_frames=cfg.model.frames, mean=(0.5,) * 3, std=(0.5,) * 3)  # [-1, 1], the tokenizer's range
    dataset = build_dataset(data_cfg, seed=cfg.train.seed)
    samples = [dataset[i] for i in range(len(dataset))]  # epoch 0's clips, fixed once (they are tokenised and cached)
    clips = torch.stack([s["frames"] for s in samples])
    actions = torch.stack([s["actions"] for s in samples]) if "actions" in samples[0] else None
    return clips, actions, f"data-{split}-{data_fingerprint(clips)}"


class TokenClipDataset(torch.utils.data.Dataset):
    """Cached token clips (B, T, h, w) for the one training loop."""

    def __init__(self, tokens: torch.Tensor, actions: torch.Tensor | None):
        self.tokens, self.actions = tokens, actions

    def __len__(self) -> int:
        return len(self.tokens)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        sample = {"tokens": self.tokens[i]}
        if self.actions is not None:
            sample["actions"] = self.actions[i].float()
        return sample


# --------------------------------------------------------------------------------------------
# Steps
# --------------------------------------------------------------------------------------------
def step_videos(cfg: MaskViTRunConfig) -> None:
    for split in ("train", "heldout"):
        clips, _, _ = clip_tensors(cfg, split)
        print(f"{split}: {tuple(clips.shape)} clips")


def step_tokenizer(cfg: MaskViTRunConfig, force: bool = False) -> VQTokenizer:
    """Training frames -> `TokenizerTraining` through stp.train.train (run folder run_dir/tokenizer/,
    resumed if interrupted; code usage over one epoch in its metrics.jsonl) -> run_dir/tokenizer.pt."""
    from stp.train import train

    path = run_path(cfg, "tokenizer.pt")
    if path.is_file() and not force:
        return load_tokenizer(path)
    clips, _, _ = clip_tensors(cfg, "train")
    frames = clips.flatten(0, 1)
    tc = replace(cfg.tokenizer_train, run_dir=str(run_path(cfg, "tokenizer")))
    torch.manual_seed(tc.seed)
    tokenizer = VQTokenizer(cfg.tokenizer)
    steps_per_epoch = len(frames) // (tc.effective_batch_size or tc.batch_size * tc.accum_iter)
    train(TokenizerTraining(tokenizer, usage_window=max(1, steps_per_epoch)), FrameDataset(frames), tc, resume=True)
    save_tokenizer(tokenizer, path)
    return tokenizer.eval()


def tokens_of(cfg: MaskViTRunConfig, tokenizer: VQTokenizer, split: str):
    clips, actions, fingerprint = clip_tensors(cfg, split)
    tokens = tokenize_clips(tokenizer, clips, cache_dir=run_path(cfg, "token_cache"), fingerprint=fingerprint)
    return clips, tokens, actions


def step_train(cfg: MaskViTRunConfig, force: bool = False) -> Path:
    from stp.train import train

    out = run_path(cfg, "maskvit.safetensors")
    if out.is_file() and not force:
        return out
    tokenizer = step_tokenizer(cfg)
    _, tokens, actions = tokens_of(cfg, tokenizer, "train")
    torch.manual_seed(cfg.train.seed)
    model = MaskViT(cfg.model)
    train_cfg = replace(cfg.train, run_dir=str(run_path(cfg, "transformer")))
    train(model, TokenClipDataset(tokens, actions if cfg.model.action_dim > 0 else None), train_cfg, resume=True)
    save_maskvit(out, model.eval(), tokenizer)
    return out


def write_media(out_dir: Path, index: int, context: np.ndarray, truth: np.ndarray, pred: np.ndarray) -> None:
    """A PNG strip (rows: ground truth, prediction; context frames shown in both) and a GIF (truth | prediction)."""
    import imageio.v2 as imageio

    top = np.concatenate(list(np.concatenate([context, truth])), axis=1)
    bottom = np.concatenate(list(np.concatenate([context, pred])), axis=1)
    imageio.imwrite(out_dir / f"strip_{index:03d}.png", np.concatenate([top, bottom], axis=0))
    frames = [np.concatenate([a, b], axis=1) for a, b in zip(np.concatenate([context, truth]), np.concatenate([context, pred]))]
    imageio.mimsave(out_dir / f"video_{index:03d}.gif", frames, duration=0.25, loop=0)


def step_predict(cfg: MaskViTRunConfig, checkpoint: str | None, media: int = 4, out: str = "predict",
                 shuffle_actions: bool = False) -> dict:
    m = cfg.metrics
    device = "cuda" if torch.cuda.is_available() else "cpu"
    # weight files are checked before the (long) prediction
    lpips_model = load_lpips(m.lpips_weights, m.lpips_net, device) if m.lpips_weights else None
    i3d = load_i3d(m.i3d_weights, device) if m.i3d_weights else None
    model, tokenizer = load_maskvit(checkpoint or step_train(cfg))
    clips, tokens, actions = tokens_of(cfg, tokenizer, "heldout")
    if shuffle_actions and actions is not None:  # control: each video gets the next video's actions
        actions = torch.roll(actions, 1, dims=0)
    ctx = model.context_mask(tokens.shape[1])
    out_dir = run_path(cfg, out)
    out_dir.mkdir(parents=True, exist_ok=True)
    gen = torch.Generator().manual_seed(0)
    d = cfg.decode
    t0 = time.perf_counter()
    with torch.no_grad():
        pred_tokens, info = model.predict(tokens, actions if model.action_embed is not None else None, steps=d.steps,
                                          schedule=d.schedule, temperature=d.temperature, top_p=d.top_p, generator=gen)
        pred = torch.stack([tokenizer.decode(v) for v in pred_tokens])  # (N, T, 3, H, W)
        recon = torch.stack([tokenizer.decode(v) for v in tokens])
    seconds = time.perf_counter() - t0
    truth_u8, pred_u8, recon_u8 = to_uint8(clips).numpy(), to_uint8(pred).numpy(), to_uint8(recon).numpy()
    future = (~ctx).nonzero().flatten().numpy()
    last_ctx = int(ctx[: future[0]].nonzero().flatten().max()) if future[0] > 0 else 0
    copy_u8 = np.repeat(truth_u8[:, last_ctx : last_ctx + 1], len(future), axis=1)
    f = lambda a: a.reshape(-1, *a.shape[-3:])  # noqa: E731
    truth_f = f(truth_u8[:, future])
    results = {
        "videos": int(len(clips)),
        "frames": int(tokens.shape[1]),
        "context_frames": int(ctx.sum()),
        "decode": asdict(d),
        "forward_passes_per_video_batch": info["forward_passes"],
        "seconds": seconds,
        "shuffled_actions": shuffle_actions,
    }
    predictions = {"maskvit": pred_u8[:, future], "copy_last_frame": copy_u8, "tokenizer_reconstruction": recon_u8[:, future]}
    if i3d is not None:
        truth_features = i3d_features(truth_u8, i3d, device=device)
    for name, frames in predictions.items():
        p, s = psnr_ssim(f(frames), truth_f)
        results[name] = {"psnr": p, "ssim": s}
        if lpips_model is not None:
            results[name]["lpips"] = lpips_distance(f(frames), truth_f, lpips_model)
        if i3d is not None:  # over whole clips: the true context frames + this row's predicted frames (BAIR protocol)
            clip = truth_u8.copy()
            clip[:, future] = frames
            fvd_record = fvd(i3d_features(clip, i3d, device=device), truth_features)
            results[name]["fvd"] = fvd_record.pop("value")  # the rest (num_videos, warning) is the same for every row
    results["per_step_psnr"] = {
        name: [psnr_ssim(predictions[name][:, k], truth_u8[:, t])[0] for k, t in enumerate(future)]
        for name in ("maskvit", "copy_last_frame")
    }
    # Never a proxy under their names: without the user's weight files they are not computed.
    arch, file_name, _ = LPIPS_NETS[m.lpips_net]
    results["lpips"] = ({"net": m.lpips_net, "version": "0.1", "weights": m.lpips_weights, "over": "predicted frames, mean"}
                        if lpips_model is not None else
                        f"not computed: set metrics.lpips_weights=<torchvision {arch} state dict, e.g. {file_name}> (net: metrics.lpips_net)")
    results["fvd"] = ({"weights": m.i3d_weights, "frames": int(tokens.shape[1]), "i3d_frames": i3d_frames(int(tokens.shape[1])),
                       "over": "whole clips: true context + predicted frames", **fvd_record}
                      if i3d is not None else "not computed: set metrics.i3d_weights=<the I3D TorchScript file i3d_torchscript.pt>")
    for i in range(min(media, len(clips))):
        ctx_frames = truth_u8[i, ctx.numpy()]
        write_media(out_dir, i, ctx_frames, truth_u8[i, future], pred_u8[i, future])
    (out_dir / "metrics.json").write_text(json.dumps(results, indent=2))
    return results


def step_plan(cfg: MaskViTRunConfig, checkpoint: str | None) -> list[dict]:
    from maskvit.plan import evaluate_planning

    model = tokenizer = None
    if "maskvit_cem" in cfg.plan.policies:
        model, tokenizer = load_maskvit(checkpoint or step_train(cfg))
    return evaluate_planning(model, tokenizer, cfg.videos, cfg.plan, run_path(cfg, "plan_results.jsonl"),
                             cfg.plan.schedule, cfg.plan.temperature)


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------
def load_run_config(args: argparse.Namespace) -> MaskViTRunConfig:
    cfg = load_config(MaskViTRunConfig, args.config, args.overrides)
    torch.set_num_threads(cfg.threads)
    Path(cfg.run_dir).mkdir(parents=True, exist_ok=True)
    save_config(cfg, Path(cfg.run_dir) / f"config_{args.step}.yaml")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s",
                        handlers=[logging.FileHandler(Path(cfg.run_dir) / "maskvit.log"), logging.StreamHandler()])
    return cfg


def _run(args: argparse.Namespace) -> int:
    cfg = load_run_config(args)
    if args.step == "videos":
        step_videos(cfg)
    elif args.step == "tokenizer":
        step_tokenizer(cfg, force=args.force)
        print(f"tokenizer: {run_path(cfg, 'tokenizer.pt')} (metrics: {run_path(cfg, 'tokenizer') / 'metrics.jsonl'})")
    elif args.step == "train":
        print(f"checkpoint: {step_train(cfg, force=args.force)}")
    elif args.step == "predict":
        results = step_predict(cfg, args.checkpoint,
                               out=args.out, shuffle_actions=args.shuffle_actions)
        print(json.dumps({k: results[k] for k in ("maskvit", "copy_last_frame", "tokenizer_reconstruction", "lpips", "fvd")}, indent=2))
    elif args.step == "plan":
        records = step_plan(cfg, args.checkpoint)
        for policy in sorted({r["policy"] for r in records}):
            rs = [r for r in records if r["policy"] == policy]
            print(f"{policy}: success {sum(r['success'] for r in rs)}/{len(rs)}, mean final distance {np.mean([r['final_distance'] for r in rs]):.3f} m")
    return 0


def register(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="step", metavar="step", required=True)
    texts = {
        "videos": "collect random-action sim videos (train and held-out)",
        "tokenizer": "train the per-frame VQ tokenizer",
        "train": "train MaskViT on cached tokens through the stp training loop",
        "predict": "predict held-out videos: GIF/PNG and PSNR/SSIM (LPIPS/FVD with metrics.lpips_weights/i3d_weights) vs copy-last-frame",
        "plan": "CEM visual MPC with the trained model vs a random policy",
    }
    for name, text in texts.items():
        p = sub.add_parser(name, help=text, description=text)
        p.add_argument("--config", default="maskvit/cpu", help="config under configs/ or a YAML path (default maskvit/cpu)")
        p.add_argument("overrides", nargs="*", help="dotted overrides, e.g. train.max_steps=100")
        p.add_argument("--force", action="store_true", help="redo the step even if its output exists")
        if name in ("predict", "plan"):
            p.add_argument("--checkpoint", default=None, help="a MaskViT .safetensors (default: run_dir/maskvit.safetensors)")
        if name == "predict":
            p.add_argument("--out", default="predict", help="output folder under run_dir (default predict)")
            p.add_argument("--shuffle-actions", action="store_true", help="control run: give each video another video's actions")
        p.set_defaults(func=_run)

