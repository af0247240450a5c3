"""Frame pairs per second the STP data loader delivers vs what a training step consumes.

Writes a small synthetic corpus (videos and EgoClip-style PNG frames, 320x256 like Ego4D's
256-px frames) to a temp folder, then measures in this one process:
  1. loader throughput (pairs/s) with 0, 1, 2 worker processes, for each source kind;
  2. the training step's consumption (pairs/s) of the tiny STP model
     (`stp_vit_tiny_patch16`, forward + backward + AdamW step) on an in-memory batch;
  3. the same training step fed by the loader (2 workers), which shows whether the step waits
     for data when loader and model share the CPU.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/data_loading.py            # CPU profile: 112 px, batch 32
    .venv/bin/python benchmarks/data_loading.py --image-size 224 --batch-size 64 --batches 20

Ratios (loader / step) above 1 mean the model never waits for data.
"""

from __future__ import annotations

import argparse
import logging
import os
import tempfile
import time
from pathlib import Path

import av
import numpy as np
import torch

from stp.data import ClipDataset, EgoClipSource, VideoFolderSource, make_loader


def synthetic_frame(i: int, seed: int, height: int = 256, width: int = 320) -> np.ndarray:
    """A textured scene with a square moving across it (compresses like camera footage, not like noise)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:height, 0:width]
    base = (np.sin(x / (9 + seed)) + np.cos(y / 13)) * 50 + 120
    img = np.stack([base, base[:, ::-1], base[::-1]], axis=-1)
    img += rng.normal(0, 6, img.shape)
    top, left = (5 + 2 * i) % (height - 40), (3 * i) % (width - 40)
    img[top:top + 40, left:left + 40] = (230, 40, 40)
    return np.clip(img, 0, 255).astype(np.uint8)


def write_corpus(root: Path, num_clips: int, frames_per_clip: int) -> tuple[Path, Path, Path]:
    from PIL import Image

    videos, frames = root / "videos", root / "frames"
    videos.mkdir()
    rows = ["video_uid\tnarration_source\tnarration_ind\tclip_text\tlength"]
    for c in range(num_clips):
        images = [synthetic_frame(i, c) for i in range(frames_per_clip)]
        with av.open(str(videos / f"clip{c}.mp4"), "w") as container:
            stream = container.add_stream("libx264", rate=30)
            stream.width, stream.height, stream.pix_fmt = 320, 256, "yuv420p"
            stream.options = {"crf": "23", "g": "32"}  # a keyframe every 32 frames
            for image in images:
                for packet in stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
                    container.mux(packet)
            for packet in stream.encode():
                container.mux(packet)
        folder = frames / f"uid{c}" / f"narration_pass_1_{c}_clip"
        folder.mkdir(parents=True)
        for i, image in enumerate(images):
            Image.fromarray(image).save(folder / f"{i}.png", compress_level=1)
        rows.append(f"uid{c}\tnarration_pass_1\t{c}\t#C C moves\t{frames_per_clip}")
    manifest = root / "egoclip.csv"
    manifest.write_text("\n".join(rows) + "\n")
    return videos, frames, manifest


def loader_rate(dataset: ClipDataset, batch_size: int, workers: int, batches: int) -> float:
    """Pairs per second over `batches` batches, after one warm-up batch (worker start-up excluded).
    In-process loading (workers=0) runs with one torch thread, like each worker process."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    sampler = torch.utils.data.RandomSampler(dataset, replacement=True, num_samples=batch_size * (batches + 1),
                                             generator=torch.Generator().manual_seed(0))
    loader = make_loader(dataset, batch_size, sampler=sampler, num_workers=workers)
    iterator = iter(loader)
    next(iterator)
    start = time.perf_counter()
    count = sum(batch["frames"].shape[0] for batch in iterator)
    rate = count / (time.perf_counter() - start)
    del iterator, loader
    torch.set_num_threads(threads)
    return rate


def manifest_scale(rows: int, folder: Path) -> None:
    """Open a synthetic EgoClip manifest of `rows` rows (verify_files=False) and build the dataset."""
    import resource

    manifest = folder / "big.csv"
    with open(manifest, "w") as handle:
        handle.write("video_uid\tnarration_source\tnarration_ind\tclip_text\tlength\n")
        for i in range(rows):
            handle.write(f"{i % 5000:08d}-aaaa-bbbb-cccc-0123456789ab\tnarration_pass_1\t{i}\t#C C picks a cup\t{60 + i % 50}\n")
    start = time.perf_counter()
    source = EgoClipSource(folder, manifest, verify_files=False)
    dataset = ClipDataset([source], num_frames=2)
    print(f"manifest: {rows} rows opened in {time.perf_counter() - start:.1f} s ({len(dataset)} samples), "
          f"clip ids {source.clips.ids.nbytes / 1e6:.0f} MB, peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3:.0f} MB")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--image-size", type=int, default=112)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--batches", type=int, default=8, help="timed batches per measurement")
    parser.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--clips", type=int, default=4)
    parser.add_argument("--frames-per-clip", type=int, default=96)
    parser.add_argument("--model", default="stp_vit_tiny_patch16")
    parser.add_argument("--threads", type=int, default=min(2, os.cpu_count() or 1), help="torch threads of the training step")
    parser.add_argument("--manifest-rows", type=int, default=0, help="only time opening a synthetic EgoClip manifest this long")
    args = parser.parse_args()
    if args.manifest_rows:
        with tempfile.TemporaryDirectory() as tmp:
            manifest_scale(args.manifest_rows, Path(tmp))
        return
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(args.threads)
    print(f"machine: {os.cpu_count()} CPU cores, torch {torch.__version__}, {args.threads} training threads; "
          f"image {args.image_size} px, batch {args.batch_size}, {args.batches} timed batches; "
          f"load average {os.getloadavg()[0]:.1f} (other processes share these cores)")

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        videos, frames, manifest = write_corpus(Path(tmp), args.clips, args.frames_per_clip)
        print(f"corpus: {args.clips} clips x {args.frames_per_clip} frames of 320x256 (mp4 + PNG), "
              f"written in {time.perf_counter() - t0:.1f} s")
        common = dict(num_frames=2, frame_interval=16, image_size=args.image_size, frames_per_sample=8)
        datasets = {
            "videos (mp4, seek + decode)": ClipDataset([VideoFolderSource(videos, cache_dir=Path(tmp) / "index")], **common),
            "egoclip (PNG frames)": ClipDataset([EgoClipSource(frames, manifest)], **common),
        }
        rates: dict[tuple[str, int], float] = {}
        for name, dataset in datasets.items():
            for workers in args.workers:
                rates[name, workers] = loader_rate(dataset, args.batch_size, workers, args.batches)
                print(f"loader  {name:<28} workers={workers}: {rates[name, workers]:8.1f} pairs/s")

        try:
            from stp.models import create_model
        except ImportError as error:  # the models package lands separately
            print(f"training step: not measured ({error})")
            return
        model = create_model(args.model, img_size=args.image_size)
        optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4, betas=(0.9, 0.95), weight_decay=0.05)

        def step(batch) -> None:
            loss = model(batch)["loss"]
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()

        batch = {"frames": torch.randn(args.batch_size, 2, 3, args.image_size, args.image_size)}
        step(batch)
        start = time.perf_counter()
        for _ in range(args.batches):
            step(batch)
        consumed = args.batch_size * args.batches / (time.perf_counter() - start)
        print(f"step    {args.model} fwd+bwd+AdamW (in-memory batch): {consumed:8.1f} pairs/s")

        fed = {}
        for name, dataset in datasets.items():
            workers = max(args.workers)
            sampler = torch.utils.data.RandomSampler(dataset, replacement=True, num_samples=args.batch_size * (args.batches + 1),
                                                     generator=torch.Generator().manual_seed(1))
            iterator = iter(make_loader(dataset, args.batch_size, sampler=sampler, num_workers=workers))
            step(next(iterator))
            start = time.perf_counter()
            count = 0
            for batch in iterator:
                step(batch)
                count += batch["frames"].shape[0]
            fed[name] = count / (time.perf_counter() - start)
            print(f"step    fed by loader {name:<28} workers={workers}: {fed[name]:8.1f} pairs/s")
            del iterator

        print("\nsummary (loader pairs/s / training-step pairs/s):")
        for (name, workers), rate in rates.items():
            print(f"  {name:<28} workers={workers}: {rate:8.1f} / {consumed:.1f} = {rate / consumed:5.2f}x")
        for name, rate in fed.items():
            print(f"  training fed by {name:<28}: {rate:.1f} pairs/s = {rate / consumed:.2f}x of the in-memory step")


if __name__ == "__main__":
    main()
