"""The `amp` setting (stp.precision): run-time bf16 detection, bf16 frozen-encoder embeddings within the
stated tolerance of fp32 on real rendered frames, precision in the encoder hash and the embedding cache key,
and the tiny STP step under bf16 autocast."""

from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from eval.features import cache_key, encode_frames
from stp.formats.random_init import random_encoder
from stp.models import create_model
from stp.precision import autocast, cpu_bf16_features, resolve_precision


def test_resolve_precision_and_run_time_detection():
    flags = set(Path("/proc/cpuinfo").read_text().split()) if Path("/proc/cpuinfo").is_file() else set()
    assert set(cpu_bf16_features()) == {"amx_bf16", "avx512_bf16"} & flags
    assert resolve_precision("auto", "cpu") == ("bf16" if cpu_bf16_features() else "fp32")
    assert resolve_precision("auto", "cuda") == "bf16"  # resolving needs no GPU
    assert resolve_precision("none", "cuda") == "fp32" and resolve_precision("bf16", "cpu") == "bf16"
    with pytest.raises(ValueError, match="amp must be one of auto, bf16, fp16, none, got 'bfloat16'"):
        resolve_precision("bfloat16", "cpu")
    with pytest.raises(ValueError, match="precision must be one of fp32, bf16, fp16, got 'auto'"):
        autocast("auto", "cpu")
    with autocast("bf16", "cpu"):
        assert (torch.ones(2, 2) @ torch.ones(2, 2)).dtype == torch.bfloat16
        with autocast("fp32", "cpu"):  # fp32 switches an enclosing autocast off
            assert (torch.ones(2, 2) @ torch.ones(2, 2)).dtype == torch.float32


@pytest.fixture(scope="module")
def metaworld_frames():
    """Real 112 px MetaWorld frames: two tasks x two seeds, corner camera."""
    from eval.suites import get_suite

    suite, frames = get_suite("metaworld"), []
    for task in ("drawer-open", "button-press-topdown"):
        with suite.make_env(task, cameras=("corner",), image_size=112) as env:
            frames += [env.reset(seed).images["corner"] for seed in (1, 2)]
    return np.stack(frames)


@pytest.mark.parametrize("arch,image_size", [("vit_tiny_patch16", 112), ("vit_base_patch16", 224)])
def test_bf16_frozen_embeddings_are_within_tolerance_of_fp32(metaworld_frames, arch, image_size):
    """The tolerance docs/models.md states: cosine >= 0.9999 per frame, and >= 0.95 after removing the
    frames' fp32 mean (the part of an embedding that tells frames apart; measured 0.988 tiny, 0.971 base)."""
    encoder = random_encoder(arch, image_size)
    fp32 = encode_frames(encoder, metaworld_frames)
    fp32_hash = encoder.fingerprint
    encoder.set_precision("bf16")
    bf16 = encode_frames(encoder, metaworld_frames)
    assert bf16.dtype == torch.float32 and not torch.equal(bf16, fp32)  # bf16 did run
    assert F.cosine_similarity(bf16, fp32).min() >= 0.9999
    mean = fp32.mean(0, keepdim=True)
    assert F.cosine_similarity(bf16 - mean, fp32 - mean).min() >= 0.95
    # The precision is part of the hash that keys the embedding cache and the results' run ids.
    assert encoder.fingerprint != fp32_hash
    assert encoder.set_precision("fp32").fingerprint == fp32_hash
    with pytest.raises(ValueError, match="precision must be one of"):
        encoder.set_precision("auto")


def test_embedding_cache_key_includes_the_precision():
    fp32 = cache_key("enc", "data", "corner", 112)
    assert cache_key("enc", "data", "corner", 112, "fp32") == fp32
    assert len({fp32, cache_key("enc", "data", "corner", 112, "bf16"), cache_key("enc", "data", "corner", 112, "fp16")}) == 3


def test_tiny_stp_step_under_bf16_autocast_matches_fp32():
    """The tiny STP objective under CPU bf16 autocast: loss within 2% of fp32, gradients aligned."""
    torch.manual_seed(0)
    model = create_model("stp_vit_tiny_patch16", img_size=64, depth=4, decoder_depth=2)
    frames = torch.randn(8, 2, 3, 64, 64)
    batch = {"frames": frames, "mask_noise": torch.rand(8, 2, model.num_patches)}
    results = {}
    for precision in ("fp32", "bf16"):
        model.zero_grad()
        with autocast(precision, "cpu"):
            loss = model(batch)["loss"]
        assert loss.dtype == torch.float32
        loss.backward()
        grads = torch.cat([p.grad.flatten() for p in model.parameters() if p.grad is not None])
        results[precision] = (loss.item(), grads)
    (loss32, grad32), (loss16, grad16) = results["fp32"], results["bf16"]
    assert abs(loss16 - loss32) <= 0.02 * loss32
    assert F.cosine_similarity(grad16, grad32, dim=0) >= 0.99


def test_bc_records_the_encoder_precision_in_its_hash():
    from eval.bc import build_encoder

    encoder, fp32 = build_encoder("random:vit_tiny_patch16:32", 32)
    _, bf16 = build_encoder("random:vit_tiny_patch16:32", 32, precision="bf16")
    assert (fp32["precision"], bf16["precision"], encoder.precision) == ("fp32", "bf16", "fp32")
    assert bf16["hash"] != fp32["hash"]  # results' run ids and embedding caches of the two never mix


def test_training_records_the_resolved_precision(video_folder, tmp_path):
    """`amp: auto` resolves at run time; what ran is in every metrics record and in the checkpoint metadata."""
    import json

    from stp.pretrain import run_training
    from test_train import make_config

    checkpoint = run_training(make_config(video_folder, tmp_path / "run", "stp", max_steps=2, log_every=1, amp="auto"))
    expected = resolve_precision("auto", "cpu")
    records = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [r["precision"] for r in records] == [expected, expected]
    assert json.loads((checkpoint / "config.json").read_text())["precision"] == expected


@pytest.mark.slow
def test_gpu_script_runs_every_part_in_cpu_smoke_mode(tmp_path):
    """benchmarks/gpu.sh --cpu-smoke: the GPU script's four parts at tiny sizes on the CPU (a run check, no timings)."""
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHON": sys.executable, "WORK": str(tmp_path), "OMP_NUM_THREADS": "1", "STP_CACHE": str(tmp_path / "stp")}
    run = subprocess.run(["bash", str(root / "benchmarks" / "gpu.sh"), "--cpu-smoke"], env=env, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    out = run.stdout
    for variant in ("reference", "fp32", "bf16", "explicit-bf16"):
        assert f"stp_vit_tiny_patch16       32     2 {variant}" in out
    assert "vit_tiny_patch16     32     2" in out and "bf16: " in out and "fp32: " in out
    assert "encoder random:vit_tiny_patch16 (bf16)" in out or "encoder random:vit_tiny_patch16 (fp32)" in out
    assert "env steps/s" in out and (tmp_path / "bc" / "results.jsonl").is_file()
