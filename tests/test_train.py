"""The training loop on real video files: losses fall, exact resume, torchrun DDP equals one process."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from stp.checkpoint import read_checkpoint
from stp.config import from_dict
from stp.pretrain import run_training
from stp.train import GlobalBatchSampler, TrainConfig, learning_rate, param_groups

def make_config(video_folder: Path, run_dir: Path, objective: str, **top) -> TrainConfig:
    data = {
        "sources": [{"kind": "videos", "path": str(video_folder)}], "cache_dir": str(run_dir.parent / "index"),
        "image_size": 32, "num_frames": 1 if objective == "mae" else 2, "frame_interval": 4,
        "sampling": "fixed", "frames_per_sample": 4, "num_workers": 0,
    }
    kwargs = {"depth": 2, "decoder_embed_dim": 64, "decoder_depth": 1, "decoder_num_heads": 4}
    if objective == "stp":
        kwargs.update(current_mask_ratio=0.5, future_mask_ratio=0.75)
    else:
        kwargs.update(mask_ratio=0.5)
    config = {
        "model": {"name": f"{objective}_vit_tiny_patch16", "kwargs": kwargs},
        "data": data,
        "optim": {"lr": 1e-3, "warmup_steps": 3},
        "batch_size": 8, "max_steps": 40, "run_dir": str(run_dir), "checkpoint_every": 1000,
        "log_every": 5, "preview_every": 1000, "amp": "none", "seed": 3, "deterministic": True,
    }
    for key, value in top.items():
        config[key] = value
    return from_dict(TrainConfig, config)


def read_metrics(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def weights(checkpoint: Path) -> dict[str, torch.Tensor]:
    return read_checkpoint(checkpoint)[0]


def test_lr_schedule_and_param_groups():
    assert learning_rate(0, 1.0, 0.0, 10, 100) == pytest.approx(0.1)
    assert learning_rate(9, 1.0, 0.0, 10, 100) == pytest.approx(1.0)
    assert learning_rate(10, 1.0, 0.0, 10, 100) == pytest.approx(1.0)
    assert learning_rate(55, 1.0, 0.1, 10, 100) == pytest.approx(0.1 + 0.9 * 0.5)
    assert learning_rate(100, 1.0, 0.1, 10, 100) == pytest.approx(0.1)
    from stp.models import create_model

    model = create_model("stp_vit_tiny_patch16", img_size=32, depth=1, decoder_depth=1)
    decay, no_decay = param_groups(model, 0.05)
    named = {id(p): n for n, p in model.named_parameters()}
    no_decay_names = {named[id(p)] for p in no_decay["params"]}
    assert {"cls_token", "mask_token", "blocks.0.norm1.weight", "blocks.0.attn.qkv.bias"} <= no_decay_names
    assert "blocks.0.attn.qkv.weight" in {named[id(p)] for p in decay["params"]}
    assert "pos_embed" not in named.values() or all("pos_embed" not in named[id(p)] for p in decay["params"])


def test_sampler_splits_global_batches_into_rank_chunks():
    single = list(GlobalBatchSampler(20, 8, seed=1))
    ranks = [list(GlobalBatchSampler(20, 4, seed=1, rank=r, world_size=2)) for r in range(2)]
    assert len(single) == 16
    assert single[0:4] == ranks[0][0:4] and single[4:8] == ranks[1][0:4] and single[8:12] == ranks[0][4:8]
    resumed = GlobalBatchSampler(20, 8, seed=1)
    resumed.set_position(0, 1)
    assert list(resumed) == single[8:]


@pytest.mark.parametrize("objective", ["mae", "stp"])
def test_loss_falls_on_a_toy_video_and_run_folder_is_complete(video_folder, tmp_path, objective):
    run_dir = tmp_path / objective
    cfg = make_config(video_folder, run_dir, objective, preview_every=40)
    checkpoint = run_training(cfg)
    metrics = read_metrics(run_dir)
    assert [m["step"] for m in metrics] == [5, 10, 15, 20, 25, 30, 35, 40]
    assert metrics[-1]["loss"] < 0.8 * metrics[0]["loss"], [m["loss"] for m in metrics]
    if objective == "stp":
        assert {"loss_spatial", "loss_temporal"} <= set(metrics[-1])
    assert (run_dir / "config.yaml").is_file() and yaml.safe_load((run_dir / "config.yaml").read_text())["max_steps"] == 40
    assert (run_dir / "previews" / "step_00000040.png").stat().st_size > 1000
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run_dir / "tb"))
    events.Reload()
    assert "train/loss" in events.Tags()["scalars"]
    previews = events.Images("previews/reconstruction")  # the same grid as the PNG, in TensorBoard
    assert [p.step for p in previews] == [40] and previews[0].width > 100 and previews[0].height > 100
    assert any((run_dir / "tb").iterdir())
    assert checkpoint.name == "step_00000040" and (checkpoint / "training_state.pt").is_file()
    config = json.loads((checkpoint / "config.json").read_text())
    assert config["objective"] == objective and config["image_size"] == 32 and config["step"] == 40


def test_killed_and_resumed_run_ends_with_the_same_weights(video_folder, tmp_path):
    # 3 clips x 10 samples = 30 samples, batch 8: 3 steps per epoch, so the resume lands mid-epoch.
    full = make_config(video_folder, tmp_path / "full", "stp", max_steps=8, checkpoint_every=4, keep_last=5)
    final = run_training(full)
    # The interrupted run: the same run folder as it was after step 4 (the step-8 checkpoint never written).
    interrupted = tmp_path / "interrupted"
    shutil.copytree(tmp_path / "full", interrupted)
    shutil.rmtree(interrupted / "checkpoints" / "step_00000008")
    resumed_cfg = make_config(video_folder, interrupted, "stp", max_steps=8, checkpoint_every=4, keep_last=5)
    resumed = run_training(resumed_cfg, resume=True)
    a, b = weights(final), weights(resumed)
    assert a.keys() == b.keys()
    for name in a:
        assert torch.equal(a[name], b[name]), name
    state = torch.load(resumed / "training_state.pt", weights_only=True)
    assert state["step"] == 8 and state["epoch"] == 2 and state["batch_in_epoch"] == 2


@pytest.mark.slow
def test_two_process_gloo_ddp_matches_one_process(video_folder, tmp_path):
    one = make_config(video_folder, tmp_path / "one", "stp", max_steps=4, batch_size=8)
    single = run_training(one)
    two_dir = tmp_path / "two"
    cfg = make_config(video_folder, two_dir, "stp", max_steps=4, batch_size=4)
    config_path = tmp_path / "two.yaml"
    from stp.config import to_dict

    config_path.write_text(yaml.safe_dump(to_dict(cfg)))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    result = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
         "-m", "stp.cli", "pretrain", "--config", str(config_path)],
        env=env, capture_output=True, text=True, timeout=600,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    a, b = weights(single), weights(two_dir / "checkpoints" / "step_00000004")
    for name in a:
        # Key biases get an exactly zero gradient (softmax ignores a constant added to every logit
        # of a query), so theirs is float noise that depends on the summation order, and Adam turns
        # noise into steps of up to lr: they may differ by up to the sum of the lrs (4 steps, warm-up
        # 1/3, 2/3, 1 x 1e-3 then 1e-3: < 3e-3 each way). Everything else must agree to 1e-4.
        free = torch.ones_like(a[name], dtype=torch.bool)
        if name.endswith("qkv.bias"):
            free[a[name].numel() // 3 : 2 * a[name].numel() // 3] = False
        elif name.endswith("kv.bias"):
            free[: a[name].numel() // 2] = False
        assert torch.allclose(a[name][free], b[name][free], atol=1e-4, rtol=1e-3), (name, (a[name] - b[name])[free].abs().max())
        assert ((a[name] - b[name])[~free].abs() < 6e-3).all(), name
    # The logged losses are the global-batch means in both runs (DDP averages them over ranks).
    loss_one, loss_two = read_metrics(tmp_path / "one")[-1]["loss"], read_metrics(two_dir)[-1]["loss"]
    assert loss_one == pytest.approx(loss_two, rel=1e-4)


def test_post_pretrain_starts_from_a_released_style_pth_with_its_decoders(video_folder, tmp_path):
    """`stp post-pretrain --init X.pth`: encoder AND decoders come from the checkpoint (released STP layout)."""
    from stp.cli import main
    from stp.config import load_config
    from stp.models import create_model
    from stp.pretrain import init_model_from

    torch.manual_seed(0)
    released = create_model("stp_vit_tiny_patch16", img_size=32, depth=2, decoder_embed_dim=64, decoder_depth=1,
                            decoder_num_heads=4)
    path = tmp_path / "stp_released.pth"
    torch.save({"model": released.state_dict(), "epoch": 49}, path)
    overrides = [f"init_from={path}", "data.image_size=32", "data.num_workers=0", "data.frames_per_sample=4",
                 "max_steps=2", "batch_size=4", "log_every=1", f"run_dir={tmp_path / 'post'}"]
    cfg = load_config(TrainConfig, "post_pretrain/metaworld_cpu", overrides)
    assert cfg.data.frame_interval == 4  # STP paper Table 5
    model, fresh = init_model_from(str(path), cfg)
    assert fresh == []
    for name, tensor in released.state_dict().items():
        assert torch.equal(model.state_dict()[name], tensor), name
    code = main(["post-pretrain", "--suite", "metaworld", "--init", str(path), "--data", str(video_folder),
                 *overrides[1:]])
    assert code == 0
    assert (tmp_path / "post" / "checkpoints" / "step_00000002" / "model.safetensors").is_file()
    assert len(read_metrics(tmp_path / "post")) == 2


def test_post_pretrain_keeps_the_checkpoints_objective(video_folder, tmp_path, caplog):
    """`stp post-pretrain --init <MAE checkpoint>` stays MAE (the config is STP's); `model.name=` picks
    another objective without tripping over the config's STP kwargs; "freshly initialised" is true."""
    import json
    import logging

    from stp.checkpoint import save_checkpoint
    from stp.cli import main
    from stp.config import load_config
    from stp.models import create_model
    from stp.pretrain import init_model_from

    torch.manual_seed(0)
    mae = create_model("mae_vit_tiny_patch16", img_size=32, depth=2, decoder_embed_dim=64, decoder_depth=1, decoder_num_heads=4)
    checkpoint = save_checkpoint(tmp_path / "mae", mae, objective="mae")
    overrides = ["data.image_size=32", "data.num_workers=0", "data.frames_per_sample=4", "max_steps=1", "batch_size=4",
                 "log_every=1"]
    cfg = load_config(TrainConfig, "post_pretrain/metaworld_cpu", overrides)
    assert cfg.model.name.startswith("stp_")
    model, fresh = init_model_from(str(checkpoint), cfg)
    assert model.model_name == "mae_vit_tiny_patch16" and fresh == []
    for name, tensor in mae.state_dict().items():
        assert torch.equal(model.state_dict()[name], tensor), name
    # Asked for STP: the encoder loads, the STP decoders are new, and are reported as such.
    stp, fresh = init_model_from(str(checkpoint), cfg, objective="stp")
    assert stp.model_name == "stp_vit_tiny_patch16" and {"decoder_blocks_2", "decoder_embed_2", "decoder_pred_2"} <= set(fresh)
    assert "blocks" not in fresh and "patch_embed" not in fresh
    # An encoder without decoders: everything but the encoder is fresh (the old check said "nothing").
    torch.save(create_model("vit_tiny_patch16", img_size=32, depth=2).state_dict(), tmp_path / "encoder.pth")
    _, fresh = init_model_from(str(tmp_path / "encoder.pth"), cfg)
    assert "decoder_blocks_2" in fresh and "mask_token" in fresh

    caplog.set_level(logging.INFO, logger="stp.train")
    assert main(["post-pretrain", "--init", str(checkpoint), "--data", str(video_folder), *overrides,
                 f"run_dir={tmp_path / 'post_mae'}"]) == 0
    config = json.loads((tmp_path / "post_mae" / "checkpoints" / "step_00000001" / "config.json").read_text())
    assert (config["objective"], config["model_name"]) == ("mae", "mae_vit_tiny_patch16")
    assert "initialised mae_vit_tiny_patch16 from" in caplog.text and "freshly initialised: nothing" in caplog.text
    # model.name=mae_... from an STP checkpoint: the inherited STP kwargs (mask ratios) are not passed to MAE.
    released = create_model("stp_vit_tiny_patch16", img_size=32, depth=2, decoder_embed_dim=64, decoder_depth=1,
                            decoder_num_heads=4)
    torch.save({"model": released.state_dict()}, tmp_path / "stp.pth")
    assert main(["post-pretrain", "--init", str(tmp_path / "stp.pth"), "--data", str(video_folder), *overrides,
                 "model.name=mae_vit_tiny_patch16", f"run_dir={tmp_path / 'post_as_mae'}"]) == 0
    config = json.loads((tmp_path / "post_as_mae" / "checkpoints" / "step_00000001" / "config.json").read_text())
    assert config["objective"] == "mae"



def test_mae_profiles_crop_scale():
    """MAE's reference RandomResizedCrop scale is (0.2, 1) (facebookresearch/mae); the paper profile follows
    it, STP's stays (0.8, 1), and the CPU MAE profile states its choice in its own YAML."""
    import yaml

    from stp.config import CONFIG_ROOT, load_config

    assert load_config(TrainConfig, "pretrain/gpu_mae").data.augment.scale == (0.2, 1.0)
    assert load_config(TrainConfig, "pretrain/gpu_stp").data.augment.scale == (0.8, 1.0)
    cpu = yaml.safe_load((CONFIG_ROOT / "pretrain" / "cpu_mae.yaml").read_text())
    assert cpu["data"]["augment"]["scale"] == [0.8, 1.0]


def test_a_warm_up_longer_than_the_run_is_clipped_with_a_warning(video_folder, tmp_path, caplog):
    cfg = make_config(video_folder, tmp_path / "run", "mae", max_steps=2, log_every=1)  # warmup_steps 3
    with caplog.at_level("WARNING", logger="stp.train"):
        run_training(cfg)
    assert any("warm-up (3 steps) is longer than the run (2 steps)" in r.getMessage() for r in caplog.records)
    lrs = [record["lr"] for record in read_metrics(tmp_path / "run")]
    assert lrs[0] < lrs[-1] == pytest.approx(1e-3)  # a ramp over the whole run, no cosine decay


def test_weights_and_biases_offline_beside_tensorboard(video_folder, tmp_path, monkeypatch):
    pytest.importorskip("wandb")  # the optional extra; make setup installs it
    monkeypatch.setenv("WANDB_SILENT", "true")
    cfg = make_config(video_folder, tmp_path / "run", "mae", max_steps=2, log_every=1, preview_every=2, wandb="offline")
    run_training(cfg)
    runs = list((tmp_path / "run" / "wandb").glob("offline-run-*"))
    assert len(runs) == 1 and next(runs[0].glob("*.wandb")).stat().st_size > 0  # no network: written for `wandb sync`
    assert any((tmp_path / "run" / "tb").iterdir())


def test_runs_in_one_process_log_to_their_own_train_log(video_folder, tmp_path):
    """The benchmark trains several runs in one process: each run's train.log holds its own lines only, and
    console handlers do not pile up (one log line printed once, however many runs came before)."""
    import logging

    from stp.pretrain import CONSOLE_LOG, console_logging
    from stp.train import TRAIN_LOG

    for name in ("first", "second"):
        cfg = make_config(video_folder, tmp_path / name, "mae", max_steps=5)
        console_logging(cfg)
        run_training(cfg)
    logging.getLogger("stp.test").info("after both runs")
    first, second = ((tmp_path / n / "train.log").read_text() for n in ("first", "second"))
    assert first.count("training mae") == 1 and second.count("training mae") == 1
    assert str(tmp_path / "second") not in first and "after both runs" not in first + second
    root = logging.getLogger()
    assert [h.get_name() for h in root.handlers].count(CONSOLE_LOG) == 1
    assert TRAIN_LOG not in [h.get_name() for h in root.handlers]
