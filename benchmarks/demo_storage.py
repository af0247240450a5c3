"""How far demo storage moves the embeddings BC trains on from the ones the rollouts see.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/demo_storage.py [--task button-press-topdown] [--size 256]

Collects one expert episode twice with `collect_demos` (lossless PNG, the default, and `video=True`,
LeRobot's AV1), renders the same seed again as a rollout would, and embeds the three frame sets with
the random-init ViT-tiny/16 (the floor of every comparison) at the protocol's encoder input size.
Prints, per storage: pixel error, the cosine similarity and the L2 distance between the embedding
of a stored frame and of the rendered one, and that distance divided by the mean frame-to-frame
change of the rendered frames' embeddings (|e_t - e_{t-1}|): above 1, compression moves a frame
further than one control step does.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from stp.env import setup_environment  # noqa: E402

setup_environment()  # headless rendering, before mujoco loads

import numpy as np  # noqa: E402
import torch  # noqa: E402

from eval.collect import collect_demos  # noqa: E402
from eval.episode import rollout_expert  # noqa: E402
from eval.features import encode_frames, iter_frames  # noqa: E402
from eval.suites import get_suite  # noqa: E402
from stp.data.lerobot import open_dataset  # noqa: E402
from stp.formats.random_init import random_encoder  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="button-press-topdown")
    parser.add_argument("--size", type=int, default=256, help="render size (the gpu profile's 256)")
    parser.add_argument("--encoder-size", type=int, default=224, help="encoder input size (the gpu profile's 224)")
    parser.add_argument("--horizon", type=int, default=100)
    parser.add_argument("--seed", type=int, default=100_000)
    args = parser.parse_args()
    camera = "top_cap2"
    suite = get_suite("metaworld")
    with suite.make_env(args.task, cameras=(camera,), image_size=args.size) as env:
        rendered = rollout_expert(env, suite.make_expert(env), args.seed, args.horizon)[0][f"image.{camera}"]
    encoder = random_encoder("vit_tiny_patch16", args.encoder_size)
    torch.set_num_threads(1)
    reference = encode_frames(encoder, rendered)
    step = (reference[1:] - reference[:-1]).norm(dim=1).mean().item()
    print(f"metaworld {args.task}, seed {args.seed}, {len(rendered)} frames at {args.size} px, random ViT-tiny/16 at "
          f"{args.encoder_size} px; mean frame-to-frame embedding change |e_t - e_(t-1)| = {step:.4f}")
    print("| storage | pixel MAE (0-255) | max pixel error | cosine(stored, rendered) mean / min | L2 shift mean | shift / frame-to-frame |")
    print("|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for storage in ("png", "video"):
            root = Path(tmp) / storage
            collect_demos("metaworld", args.task, root, num_episodes=1, base_seed=args.seed, cameras=(camera,),
                          image_size=args.size, horizon=args.horizon, keep_failed=True, progress=False,
                          video=storage == "video")
            stored = np.concatenate(list(iter_frames(open_dataset(root), camera)))
            error = np.abs(stored.astype(np.int16) - rendered.astype(np.int16))
            embedded = encode_frames(encoder, stored)
            cosine = torch.nn.functional.cosine_similarity(embedded, reference, dim=1)
            shift = (embedded - reference).norm(dim=1).mean().item()
            print(f"| {storage} | {error.mean():.3f} | {error.max()} | {cosine.mean():.6f} / {cosine.min():.6f} | "
                  f"{shift:.4f} | {shift / step:.3f} |")


if __name__ == "__main__":
    main()
