"""`stp maskvit {videos,tokenizer,train,predict,plan}`: the MaskViT pipeline (maskvit/pipeline.py), one config.

    stp maskvit videos    --config maskvit/cpu   # sim videos (random motion + noisy approaches; train + held-out), .npz
    stp maskvit tokenizer --config maskvit/cpu   # frames -> stp.train loop (run_dir/tokenizer/) -> run_dir/tokenizer.safetensors
    stp maskvit train     --config maskvit/cpu   # tokens (cached) -> stp.train loop -> run_dir/maskvit.safetensors
    stp maskvit predict   --config maskvit/cpu   # held-out videos: GIF + PNG strips, PSNR/SSIM (+ LPIPS/FVD from your weight files) vs copy-last-frame
    stp maskvit plan      --config maskvit/cpu   # CEM visual MPC: MaskViT, the oracle ladder, random; results JSONL + summary

Config: configs/maskvit/{cpu,gpu}.yaml (maskvit/config.py) plus dotted overrides.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import torch

from maskvit.config import MaskViTRunConfig
from maskvit.pipeline import TOKENIZER_FILE, run_path, step_plan, step_predict, step_tokenizer, step_train, step_videos
from stp.config import load_config, save_config
from stp import progress
from stp.io import writable_folder


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------
def load_run_config(args: argparse.Namespace) -> MaskViTRunConfig:
    cfg = load_config(MaskViTRunConfig, args.config, [*args.overrides, *(["progress=false"] if args.no_progress else [])])
    torch.set_num_threads(cfg.threads)
    if not cfg.progress:
        cfg.train.progress = cfg.tokenizer_train.progress = False
        progress.disable()  # the video collection and planning bars
    writable_folder(cfg.run_dir, "run_dir")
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
        print(f"tokenizer: {run_path(cfg, TOKENIZER_FILE)} (metrics: {run_path(cfg, 'tokenizer') / 'metrics.jsonl'})")
    elif args.step == "train":
        print(f"checkpoint: {step_train(cfg, force=args.force)}")
    elif args.step == "predict":
        results = step_predict(cfg, args.checkpoint,
                               out=args.out, shuffle_actions=args.shuffle_actions)
        print(json.dumps({k: results[k] for k in ("maskvit", "copy_last_frame", "tokenizer_reconstruction", "lpips", "fvd")}, indent=2))
    elif args.step == "plan":
        from maskvit.plan import summarize

        for policy, row in summarize(step_plan(cfg, args.checkpoint)).items():
            (s, s_lo, s_hi), (r, r_lo, r_hi), (d, d_lo, d_hi) = row["success"], row["success_any"], row["final_distance"]
            print(f"{policy}: {row['episodes']} episodes: success {s:.0%} [{s_lo:.0%}, {s_hi:.0%}], "
                  f"reached {r:.0%} [{r_lo:.0%}, {r_hi:.0%}], final distance {d:.3f} m [{d_lo:.3f}, {d_hi:.3f}], {row['wall_s']:.0f} s / episode")
    return 0


STP_COMMANDS = {"maskvit": "register"}  # the `stp` subcommands of this module (stp/registry.py)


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
        p.add_argument("--no-progress", action="store_true", help="no progress bars (progress=false; automatic off a terminal)")
        if name in ("tokenizer", "train"):
            p.add_argument("--force", action="store_true", help="redo the step even if its output exists")
        if name in ("predict", "plan"):
            p.add_argument("--checkpoint", default=None, help="a MaskViT .safetensors (default: run_dir/maskvit.safetensors)")
        if name == "predict":
            p.add_argument("--out", default="predict", help="output folder under run_dir (default predict)")
            p.add_argument("--shuffle-actions", action="store_true", help="control run: give each video another video's actions")
        p.set_defaults(func=_run)

