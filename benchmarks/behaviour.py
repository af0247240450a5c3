"""A fingerprint of what seeds determine: pre-trained weights and losses (STP, MAE), `init_from`,
encoders loaded through every ViT format, the random-init floor, and a MetaWorld demo dataset.

Run it in two checkouts and compare the JSON lines: equal lines mean a refactoring kept the
behaviour (the layout change of issue 16 was checked this way). About a minute on 2 CPU cores.

    PYTHONPATH=. OMP_NUM_THREADS=1 .venv/bin/python benchmarks/behaviour.py > behaviour.json
"""

import hashlib
import json
import os
import tempfile
from pathlib import Path

import av
import numpy as np
import torch


def tensors_hash(tensors: dict[str, torch.Tensor]) -> str:
    digest = hashlib.sha256()
    for key, value in sorted(tensors.items()):
        digest.update(key.encode())
        digest.update(value.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:16]


def toy_videos(folder: Path, count: int = 6) -> None:
    folder.mkdir()
    for i in range(count):
        with av.open(str(folder / f"v{i}.mp4"), "w") as container:
            stream = container.add_stream("libx264", rate=30)
            stream.width = stream.height = 48
            stream.pix_fmt = "yuv420p"
            stream.options = {"crf": "10"}
            for f in range(30):
                image = np.zeros((48, 48, 3), np.uint8)
                image[10:20, (f + i) % 40 : (f + i) % 40 + 8] = 255
                for packet in stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
                    container.mux(packet)
            for packet in stream.encode():
                container.mux(packet)


def main() -> None:
    from stp.env import setup_environment

    setup_environment()  # headless rendering, offline hubs (what the `stp` command does first)
    torch.set_num_threads(1)
    tmp = Path(tempfile.mkdtemp())
    os.environ["STP_CACHE"] = str(tmp / "cache")
    from eval.collect import collect_demos
    from stp import load_encoder
    from stp.checkpoint import read_checkpoint
    from stp.config import from_dict
    from stp.data.lerobot import open_dataset
    from stp.pretrain import init_model_from, run_training
    from stp.train import TrainConfig

    toy_videos(tmp / "videos")
    out = {}
    for objective in ("stp", "mae"):
        data = {"model": {"name": f"{objective}_vit_tiny_patch16", "kwargs": {"depth": 2, "decoder_depth": 1}},
                "data": {"image_size": 32, "sources": [{"kind": "videos", "path": str(tmp / "videos")}], "num_workers": 0},
                "batch_size": 2, "accum_iter": 2, "max_steps": 5, "checkpoint_every": 3, "log_every": 2, "preview_every": 4,
                "optim": {"warmup_steps": 2, "lr": 1e-3}, "run_dir": str(tmp / f"run_{objective}")}
        path = run_training(from_dict(TrainConfig, data))
        state, config = read_checkpoint(path)
        out[f"train_{objective}"] = tensors_hash(state)
        out[f"train_{objective}_objective"] = config["objective"]
        metrics = (tmp / f"run_{objective}" / "metrics.jsonl").read_text().splitlines()
        out[f"train_{objective}_losses"] = [round(json.loads(line)["loss"], 6) for line in metrics]
        torch.save({"model": state}, tmp / f"{objective}.pth")
        post = {**data, "init_from": str(tmp / f"{objective}.pth"), "model": {"name": "stp_vit_tiny_patch16", "kwargs": {}}}
        model, fresh = init_model_from(str(tmp / f"{objective}.pth"), from_dict(TrainConfig, post))
        out[f"init_from_{objective}"] = [fresh, model.model_kwargs]
        out[f"encoder_{objective}"] = load_encoder(path).fingerprint
        out[f"encoder_{objective}_pth"] = load_encoder(tmp / f"{objective}.pth").fingerprint
        out[f"encoder_{objective}_pth_64"] = load_encoder(tmp / f"{objective}.pth", image_size=64).fingerprint
    out["random"] = load_encoder("random:vit_tiny_patch16", image_size=32).fingerprint
    summary = collect_demos("metaworld", ["reach"], tmp / "demos", num_episodes=2, base_seed=5, cameras=("top_cap2",),
                            image_size=32, horizon=40, workers=1, keep_failed=True, progress=False)
    dataset = open_dataset(tmp / "demos")
    columns = dataset.hf_dataset.with_format("numpy")
    digest = hashlib.sha256()
    for key in ("action", "observation.state", "episode_seed", "next.reward"):
        digest.update(np.stack(columns[key]).tobytes())
    digest.update(np.stack([np.asarray(dataset[i]["observation.images.top_cap2"]) for i in range(0, len(dataset), 7)]).tobytes())
    out["demos"] = digest.hexdigest()[:16]
    out["demos_tasks"] = summary["tasks"]
    print(json.dumps(out, sort_keys=True, default=str))


if __name__ == "__main__":
    main()
