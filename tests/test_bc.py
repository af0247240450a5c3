"""Behaviour cloning on real MetaWorld demos, and `stp bc` end to end."""

import json

import pytest
import torch
from safetensors.torch import load_file

from eval.bc import BCConfig, FineTuneFeatures, build_encoder, completed_runs, demo_root, evaluation_epochs, run_bc, train_bc
from eval.collect import collect_demos
from eval.features import load_demos, load_frames
from eval.policy import make_policy
from stp.checkpoint import save_checkpoint
from stp.errors import CheckpointError, ConfigError, DataError
from stp.formats.random_init import random_encoder
from stp.cli import main
from stp.models import create_model
from test_features import shared_demos

CAMERA = "top_cap2"


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    """demos/drawer-open: two real expert episodes (64 px, 30 steps), shared with tests/test_features.py."""
    return shared_demos(tmp_path_factory)


def test_evaluation_epochs_every_n_and_the_last():
    assert evaluation_epochs(100, 5) == list(range(5, 101, 5))
    assert evaluation_epochs(7, 5) == [5, 7]
    assert evaluation_epochs(3, 0) == [3]


def test_bc_loss_falls_on_real_demos(demos, tmp_path):
    encoder = random_encoder("vit_tiny_patch16", 64)
    data = load_demos(encoder, demo_root(demos, "drawer-open"), [CAMERA], tmp_path, progress=False)
    inputs = data.inputs([CAMERA], 3, True)
    torch.manual_seed(0)
    policy = make_policy("mlp3_relu", inputs.shape[1], 4)
    seen = []
    losses = train_bc(inputs.__getitem__, data.actions, policy, [{"params": policy.parameters(), "lr": 1e-3}],
                      epochs=40, batch_size=16, seed=100, eval_epochs=[20, 40],
                      on_evaluate=lambda epoch, loss: seen.append((epoch, loss)), desc=None)
    assert len(losses) == 40 and [e for e, _ in seen] == [20, 40]
    assert losses[-1] < 0.3 * losses[0], losses
    policy.eval()
    final = torch.nn.functional.mse_loss(policy(inputs), data.actions)
    assert final < 0.3 * torch.mean(data.actions**2)  # far better than predicting zero


def test_finetuning_trains_the_encoder_through_the_window(demos, tmp_path):
    root = demo_root(demos, "drawer-open")
    encoder = random_encoder("vit_tiny_patch16", 64).requires_grad_(True).train()
    data = load_demos(encoder, root, [CAMERA], tmp_path, progress=False)
    features = FineTuneFeatures(encoder, load_frames(root, [CAMERA]), data, [CAMERA], 3, True)
    rows = torch.tensor([0, 31, 45])
    x = features(rows)
    # Same input function as the frozen path: equal to the cached embeddings' fused windows.
    torch.testing.assert_close(x.detach(), data.inputs([CAMERA], 3, True)[rows], atol=1e-5, rtol=1e-5)
    before = encoder.backbone.blocks[0].attn.qkv.weight.detach().clone()
    policy = make_policy("mlp3_relu", x.shape[1], 4)
    params = [{"params": policy.parameters(), "lr": 1e-3}, {"params": encoder.parameters(), "lr": 1e-4}]
    train_bc(features, data.actions, policy, params, epochs=1, batch_size=20, seed=0, eval_epochs=[], on_evaluate=None,
             desc=None)
    assert not torch.equal(before, encoder.backbone.blocks[0].attn.qkv.weight)


def test_random_encoder_floor_and_bad_inputs(tmp_path):
    encoder, info = build_encoder("random:vit_tiny_patch16:64", 112)
    assert encoder.image_size == 64 and info["name"] == "random:vit_tiny_patch16" and info["path"] is None
    assert build_encoder("random:vit_tiny_patch16", 64)[1]["hash"] == info["hash"]  # same floor for every seed
    with pytest.raises(CheckpointError, match="checkpoint .*missing.pt does not exist"):
        build_encoder(str(tmp_path / "missing.pt"), 64)
    with pytest.raises(DataError, match="no demo dataset for task 'hammer'"):
        demo_root(tmp_path, "hammer")


def test_every_encoder_is_loaded_at_the_protocol_input_size(tmp_path):
    """A checkpoint trained at 64 px and a random init both run at the protocol's encoder_image_size,
    so both see the same pixels and the same number of tokens; the record says which."""
    checkpoint = save_checkpoint(tmp_path / "mae64", create_model("mae_vit_tiny_patch16", img_size=64), objective="mae")
    trained, trained_info = build_encoder(str(checkpoint), 112)
    floor, floor_info = build_encoder("random:vit_tiny_patch16", 112)
    assert trained.image_size == floor.image_size == 112
    for info in (trained_info, floor_info):
        assert (info["image_size"], info["patch_size"], info["num_tokens"]) == (112, 16, 49)
    explicit = build_encoder("random:vit_tiny_patch16:64", 112)[1]  # asked for: kept, and recorded
    assert (explicit["image_size"], explicit["num_tokens"]) == (64, 16)


def _protocol_overrides(size=32, **extra):
    items = {"image_size": size, "encoder_image_size": size, "episodes": 2, "horizon": 8, "bc_epochs": 2, "bc_eval_every": 1,
             "num_demos": 2, **extra}
    return tuple(f"{k}={v}" for k, v in items.items())


def test_demos_on_evaluation_seeds_are_refused(tmp_path):
    root = tmp_path / "demos" / "drawer-open"
    collect_demos("metaworld", "drawer-open", root, num_episodes=2, base_seed=100, image_size=32, horizon=8,
                  keep_failed=True, progress=False)
    config = BCConfig(encoder="random:vit_tiny_patch16", demos=str(tmp_path / "demos"), out=str(tmp_path / "run"),
                      tasks=("drawer-open",), seeds=(100,), protocol_overrides=_protocol_overrides(), workers=0,
                      cache_dir=str(tmp_path / "cache"), progress=False)
    with pytest.raises(DataError, match=r"drawer-open demos use evaluation episode seeds 100, 101 \(base seeds \[100\] x 2"):
        run_bc(config)
    assert not (tmp_path / "run" / "results.jsonl").exists()
    run_bc(BCConfig(**{**config.__dict__, "seeds": (300,)}))  # other evaluation scenes: accepted
    assert (tmp_path / "run" / "results.jsonl").is_file()


def test_runs_are_identical_whatever_the_callers_thread_count(demos, tmp_path):
    """BC sums floats over threads; `threads` (default 1) fixes them, so `stp bc`, `stp demo` (which pre-trains
    with 1 thread in-process) and sweep jobs train the same policy from the same demos and seed."""
    previous = torch.get_num_threads()
    runs = []
    try:
        for callers_threads in (2, 1):
            torch.set_num_threads(callers_threads)
            out = tmp_path / f"caller{callers_threads}"
            run_bc(BCConfig(encoder="random:vit_tiny_patch16:64", demos=str(demos), out=str(out), tasks=("drawer-open",),
                            seeds=(100,), protocol_overrides=_protocol_overrides(64, bc_epochs=30, bc_eval_every=30),
                            workers=0, cache_dir=str(tmp_path / f"cache{callers_threads}"), progress=False))
            assert torch.get_num_threads() == callers_threads  # restored
            runs.append([json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()])
    finally:
        torch.set_num_threads(previous)
    assert [(r["train_loss"], r["episode_results"], r["threads"]) for r in runs[0]] == \
           [(r["train_loss"], r["episode_results"], r["threads"]) for r in runs[1]]
    policies = [load_file(*(tmp_path / f"caller{t}" / "policies" / "drawer-open").glob("seed100-*.safetensors")) for t in (2, 1)]
    assert all(torch.equal(policies[0][k], policies[1][k]) for k in policies[0])


@pytest.mark.slow
def test_per_view_policies_and_their_mean(tmp_path):
    """views=per_view (R3M kitchen): one policy per camera, each record the mean over the views."""
    root = tmp_path / "demos" / "drawer-open"
    collect_demos("metaworld", "drawer-open", root, num_episodes=2, cameras=("top_cap2", "corner"), image_size=32,
                  horizon=8, keep_failed=True, progress=False)
    out = tmp_path / "run"
    run_bc(BCConfig(encoder="random:vit_tiny_patch16", demos=str(tmp_path / "demos"), out=str(out), tasks=("drawer-open",),
                    seeds=(100,), protocol_overrides=_protocol_overrides(views="per_view", cameras="[top_cap2,corner]"),
                    workers=0, cache_dir=str(tmp_path / "cache"), progress=False))
    records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in records] == [1, 2]
    for record in records:
        assert record["views"] == "per_view" and record["cameras"] == ["top_cap2", "corner"]
        views = record["view_results"]
        assert list(views) == ["top_cap2", "corner"]
        for key in ("value", "success", "success_any", "return"):
            assert record[key] == pytest.approx((views["top_cap2"][key] + views["corner"][key]) / 2)
        assert [e["seed"] for e in record["episode_results"]] == [100, 101]
    embed_dim = 192
    for camera in ("top_cap2", "corner"):  # each policy sees one view: 3 fused frames + 4 proprio
        path = out / "policies" / "drawer-open" / f"seed100_{camera}-{records[0]['run_id']}.safetensors"
        assert load_file(path)["input_batchnorm.weight"].shape == (3 * embed_dim + 4,)
    with pytest.raises(ConfigError, match="views must be one of"):
        run_bc(BCConfig(encoder="random:vit_tiny_patch16", demos=str(tmp_path / "demos"), out=str(out),
                        protocol_overrides=("views=each",)))


RECORD_FIELDS = {
    "run_id": str, "encoder": dict, "mode": str, "suite": str, "task": str, "seed": int, "episodes": int, "epoch": int,
    "epochs": int, "final": bool, "metric": str, "value": float, "success": float, "success_any": float, "score": float,
    "return": float, "wall_time": float, "eval_time": float, "profile": str, "protocol": dict, "demos": dict,
    "episode_results": list, "train_loss": float,
}


@pytest.mark.slow
def test_stp_bc_end_to_end_writes_jsonl_and_resumes(demos, tmp_path, capsys):
    checkpoint = save_checkpoint(tmp_path / "mae_tiny", create_model("mae_vit_tiny_patch16", img_size=64), objective="mae")
    out = tmp_path / "run"
    args = ["bc", "--encoder", str(checkpoint), "--name", "mae-tiny", "--demos", str(demos), "--task", "drawer-open",
            "--out", str(out), "--seed", "100", "--set", "episodes=2", "--set", "horizon=20", "--set", "bc_epochs=4",
            "--set", "bc_eval_every=2", "--set", "image_size=64", "--set", "num_demos=2", "--workers", "2",
            f"cache_dir={tmp_path / 'cache'}", "--no-progress"]
    assert main(args) == 0
    lines = (out / "results.jsonl").read_text().splitlines()
    records = [json.loads(line) for line in lines]
    assert [r["epoch"] for r in records] == [2, 4] and [r["final"] for r in records] == [False, True]
    for record in records:
        for key, kind in RECORD_FIELDS.items():
            assert isinstance(record[key], kind), (key, record[key])
        assert record["encoder"]["name"] == "mae-tiny" and record["encoder"]["path"] == str(checkpoint.resolve())
        assert len(record["encoder"]["hash"]) == 16 and record["mode"] == "frozen"
        # Loaded at the cpu protocol's encoder_image_size, not its own 64 px.
        assert (record["encoder"]["image_size"], record["encoder"]["patch_size"], record["encoder"]["num_tokens"]) == (112, 16, 49)
        assert (record["suite"], record["task"], record["seed"], record["episodes"]) == ("metaworld", "drawer-open", 100, 2)
        assert [e["seed"] for e in record["episode_results"]] == [100, 101]
        assert 0 <= record["success"] <= record["success_any"] <= 100 and record["value"] == record["success"]
        assert record["protocol"]["horizon"] == 20 and record["demos"]["episodes"] == 2
    assert records[0]["run_id"] == records[1]["run_id"] in completed_runs(out / "results.jsonl")
    assert (out / "config.yaml").is_file() and (out / "bc.log").is_file()
    assert (out / "policies" / "drawer-open" / f"seed100-{records[0]['run_id']}.safetensors").is_file()
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(out / "tb" / "drawer-open" / "seed100"))
    events.Reload()
    assert [(e.step, e.value) for e in events.Scalars("bc/success")] == [(r["epoch"], r["value"]) for r in records]
    assert [e.value for e in events.Scalars("bc/train_loss")] == pytest.approx([r["train_loss"] for r in records])

    # The same run in another folder reproduces every number bit for bit (training and rollouts).
    assert main([a if a != str(out) else str(tmp_path / "again") for a in args]) == 0
    again = [json.loads(line) for line in (tmp_path / "again" / "results.jsonl").read_text().splitlines()]
    for a, b in zip(records, again):
        assert (a["train_loss"], a["episode_results"], a["run_id"]) == (b["train_loss"], b["episode_results"], b["run_id"])

    # Rerun: the complete (task, seed) is skipped; a fine-tuning run is a new run in the same file.
    assert main(args) == 0
    assert (out / "results.jsonl").read_text().splitlines() == lines
    assert main(args + ["--finetune", "--set", "bc_epochs=1", "--set", "finetune_batch_size=16"]) == 0
    finetuned = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()[2:]]
    assert [(r["mode"], r["epoch"], r["final"], r["lr"], r["batch_size"]) for r in finetuned] == [("finetune", 1, True, 5e-5, 16)]
    capsys.readouterr()
    assert main(["report", str(out)]) == 0
    report = capsys.readouterr().out
    assert "| mae-tiny |" in report and "| mae-tiny (E2E FT) |" in report
    assert "- metaworld `cpu` (frozen): 2 episodes per evaluation x base seeds [100], horizon 20, 2 demos, 64 px, " \
           "history 3, 4 epochs evaluated at [2, 4]; encoders ['mae-tiny']" in report


def test_default_demo_seeds_are_far_from_every_evaluation_seed():
    """Every profile's demo seeds (the range `stp demos` may try) miss its evaluation seeds, the
    default corpus' and MaskViT's video seeds; a protocol that lets them meet is refused."""
    from eval.corpus import CORPUS_EPISODES, CORPUS_SEED
    from eval.suites import get_suite
    from eval.suites.base import SuiteProtocol
    from maskvit.config import MaskViTRunConfig
    from stp.config import load_config

    corpus = set(range(CORPUS_SEED, CORPUS_SEED + 3 * CORPUS_EPISODES + 10))
    maskvit = set()
    for profile in ("cpu", "gpu"):  # videos: train + held-out seeds; planning episodes
        cfg = load_config(MaskViTRunConfig, f"maskvit/{profile}")
        maskvit |= set(range(cfg.videos.seed, cfg.videos.seed + cfg.videos.episodes + cfg.held_out_episodes))
        maskvit |= set(range(cfg.plan.seed, cfg.plan.seed + cfg.plan.episodes))
    for suite in ("metaworld", "dmcontrol", "kitchen"):
        for profile in ("cpu", "gpu"):
            protocol = get_suite(suite).protocol(profile)
            demos = set(protocol.demo_seed_range())
            assert min(demos) > max(protocol.evaluation_seeds()), (suite, profile)
            assert not demos & corpus and not demos & maskvit, (suite, profile)
    with pytest.raises(ConfigError, match="demo_base_seed 100: demo seeds 100..139 include evaluation seeds"):
        load_config(SuiteProtocol, "suites/metaworld/cpu", ["demo_base_seed=100", "num_demos=10"])
