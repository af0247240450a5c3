"""The MaskViT pipeline's steps: videos -> tokenizer -> transformer -> predict -> plan.

Every step reads its inputs from run_dir and skips work whose output exists (rerun = resume).
Frame source: the sim videos of `videos` (.npz), or any `stp.data` source (`data:` block, e.g.
LeRobot demos) by setting `frames_from: data`. The command is maskvit/cli.py.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch

from maskvit.config import MaskViTRunConfig
from maskvit.metrics import load_i3d, load_lpips, prediction_metrics
from maskvit.model import MaskViT, load_maskvit, save_maskvit
from maskvit.sim import VideoConfig, videos_or_collect
from maskvit.tokenizer import (
    FrameDataset, TokenizerTraining, VQTokenizer, data_fingerprint, load_tokenizer, save_tokenizer, to_model_range, to_uint8,
    tokenize_clips,
)
from stp.errors import CheckpointError, ConfigError

TOKENIZER_FILE = "tokenizer.safetensors"  # run_dir/TOKENIZER_FILE: the trained tokenizer (step_tokenizer)
MODEL_FILE = "maskvit.safetensors"  # run_dir/MODEL_FILE: the trained transformer with its tokenizer (step_train)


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
        raise ConfigError("frames_from: data needs heldout_data: (a DataConfig of held-out clips) for evaluation")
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
    """Collect (or check) both splits; print how much of each covers the states near the goal."""
    for split in ("train", "heldout"):
        clips, _, _ = clip_tensors(cfg, split)
        line = f"{split}: {tuple(clips.shape)} clips"
        path = run_path(cfg, f"videos_{split}.npz")
        if cfg.frames_from == "videos" and path.is_file():
            with np.load(path) as f:
                if "goal_distance" in f.files:
                    d, approach = f["goal_distance"][:, : cfg.model.frames], f["approach"]
                    line += (f"; {int(approach.sum())} noisy approaches, {int((~approach).sum())} random motion; frames with the tool "
                             f"centre within 10 cm of the goal: {int((d < 0.1).sum())} of {d.size} (random-motion videos: "
                             f"{int((d[~approach] < 0.1).sum())} of {d[~approach].size}), within 5 cm: {int((d < 0.05).sum())}")
        print(line)


def step_tokenizer(cfg: MaskViTRunConfig, force: bool = False) -> VQTokenizer:
    """Training frames -> `TokenizerTraining` through stp.train.train (run folder run_dir/tokenizer/,
    resumed if interrupted; code usage over one epoch in its metrics.jsonl) -> run_dir/tokenizer.safetensors."""
    from stp.train import train

    path = run_path(cfg, TOKENIZER_FILE)
    legacy = run_path(cfg, "tokenizer.pt")
    if legacy.is_file() and not path.is_file() and not force:
        raise CheckpointError(f"{legacy} is a pickled tokenizer of an older version; it is not loaded (unpickling runs code). "
                              f"Delete it and rerun `stp maskvit tokenizer` (or pass --force) to write {path.name}")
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

    out = run_path(cfg, MODEL_FILE)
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
    results.update(prediction_metrics(truth_u8, predictions, future, lpips_model, i3d, m.lpips_net, m.lpips_weights, m.i3d_weights, device))
    for i in range(min(media, len(clips))):
        ctx_frames = truth_u8[i, ctx.numpy()]
        write_media(out_dir, i, ctx_frames, truth_u8[i, future], pred_u8[i, future])
    (out_dir / "metrics.json").write_text(json.dumps(results, indent=2))
    return results


def step_plan(cfg: MaskViTRunConfig, checkpoint: str | None) -> list[dict]:
    from maskvit.plan import evaluate_planning

    model = tokenizer = None
    if "maskvit_cem" in cfg.plan.policies:
        if cfg.model.action_dim == 0:
            raise ConfigError("plan.policies has maskvit_cem but model.action_dim is 0: planning needs an action-conditioned model")
        model, tokenizer = load_maskvit(checkpoint or step_train(cfg))
    elif "oracle_tokenizer_cem" in cfg.plan.policies:
        tokenizer = step_tokenizer(cfg)
    return evaluate_planning(model, tokenizer, cfg.videos, cfg.plan, run_path(cfg, "plan_results.jsonl"))
