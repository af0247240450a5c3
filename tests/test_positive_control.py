"""The positive-control objective (stp/models/state.py): a ViT regressing the privileged state, through stp pretrain,
the checkpoint, load_encoder and stp bc like MAE and STP."""

import json

import numpy as np
import pytest

from eval.bc import BCConfig, run_bc
from eval.benchmark.pipeline import state_size
from stp.cli import main
from stp.config import load_config
from stp.data.config import build_dataset
from stp.errors import DataError
from stp.formats import load_encoder
from stp.train_config import TrainConfig
from test_features import shared_demos


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    return shared_demos(tmp_path_factory)


def _overrides(demos, run_dir, steps):
    return [f"data.sources=[{{kind: lerobot, path: {demos / 'drawer-open'}}}]", "data.image_size=32", "data.num_workers=0",
            "data.frames_per_sample=2", "model.kwargs.depth=2", "batch_size=8", f"max_steps={steps}", "optim.warmup_steps=2",
            f"checkpoint_every={steps}", f"preview_every={steps}", "log_every=5", f"run_dir={run_dir}", "amp=none"]


def test_state_samples_are_the_standardised_privileged_state(demos, tmp_path):
    cfg = load_config(TrainConfig, "pretrain/cpu_state", _overrides(demos, tmp_path / "run", 5))
    dataset = build_dataset(cfg.data, seed=0)
    states = np.stack([dataset[i]["states"][0].numpy() for i in range(len(dataset))])
    assert states.shape[1] == 39 and dataset[0]["frames"].shape == (1, 3, 32, 32)
    assert state_size(demos / "drawer-open") == 39  # what the benchmark pads a suite's states to
    moving = states.std(0) > 0
    assert abs(states[:, moving].mean()) < 1.5  # standardised by the dataset's own statistics


def test_states_are_zero_padded_to_data_state_dim(demos, tmp_path):
    """A suite whose tasks differ in state size trains one head: every state is padded to data.state_dim."""
    plain = build_dataset(load_config(TrainConfig, "pretrain/cpu_state", _overrides(demos, tmp_path / "a", 5)).data, seed=0)
    padded = build_dataset(load_config(TrainConfig, "pretrain/cpu_state", _overrides(demos, tmp_path / "b", 5)
                                       + ["data.state_dim=45"]).data, seed=0)
    assert padded[0]["states"].shape == (1, 45)
    np.testing.assert_array_equal(padded[0]["states"][:, :39].numpy(), plain[0]["states"].numpy())
    assert not padded[0]["states"][:, 39:].any()
    short = build_dataset(load_config(TrainConfig, "pretrain/cpu_state", _overrides(demos, tmp_path / "c", 5)
                                      + ["data.state_dim=20"]).data, seed=0)
    with pytest.raises(DataError, match="39 dims, more than data.state_dim=20"):
        short[0]


def test_positive_control_trains_and_goes_through_stp_bc(demos, tmp_path):
    run_dir = tmp_path / "state"
    assert main(["pretrain", "--config", "pretrain/cpu_state", *_overrides(demos, run_dir, 30), "--no-progress"]) == 0
    metrics = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert metrics[-1]["loss"] < 0.7 * metrics[0]["loss"], [m["loss"] for m in metrics]
    checkpoint = run_dir / "checkpoints" / "step_00000030"
    assert json.loads((checkpoint / "config.json").read_text())["objective"] == "state"
    encoder = load_encoder(str(checkpoint), image_size=32)
    assert encoder.objective == "state"  # from config.json: what marks the positive control, whatever its name
    assert encoder.embed_dim == 192 and not any("state_head" in k for k in encoder.state_dict())
    out = tmp_path / "bc"
    run_bc(BCConfig(encoder=str(checkpoint), demos=str(demos), out=str(out), tasks=("drawer-open",), seeds=(100,),
                    protocol_overrides=("image_size=64", "encoder_image_size=32", "episodes=1", "horizon=5", "bc_epochs=1",
                                        "num_demos=2"), workers=0, cache_dir=str(tmp_path / "cache"), progress=False))
    record = json.loads((out / "results.jsonl").read_text().splitlines()[-1])
    assert record["final"] and record["encoder"]["path"] == str(checkpoint.resolve())
    assert record["encoder"]["control"] == "positive"  # reports label it "(control)"
