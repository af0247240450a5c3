"""The control rows (eval/controls.py): `stp bc --encoder state / blind / pixels` on real demos and rollouts."""

import json

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from eval.bc import BCConfig, run_bc
from eval.controls import STATE_KEY, ControlEncoder
from eval.features import load_demos, read_columns
from eval.rollout_worker import embed_frames
from eval.suites import get_suite
from stp.data.lerobot import open_dataset
from stp.errors import ConfigError
from test_features import shared_demos


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    return shared_demos(tmp_path_factory)


def _overrides(**extra):
    items = {"image_size": 64, "encoder_image_size": 64, "episodes": 2, "horizon": 8, "bc_epochs": 2, "bc_eval_every": 1,
             "num_demos": 2, **extra}
    return tuple(f"{k}={v}" for k, v in items.items())


def test_state_rows_read_the_privileged_state_of_demos_and_rollouts(demos):
    """Demos: observation.environment_state; rollouts: Observation.state, the same 39-D MetaWorld observation."""
    encoder = ControlEncoder("state")
    assert encoder.views(("top_cap2", "corner")) == [("top_cap2",)] and not encoder.uses_images
    data = load_demos(encoder, demos / "drawer-open", ["top_cap2"], task="drawer-open", progress=False)
    state = read_columns(open_dataset(demos / "drawer-open"), [STATE_KEY])[STATE_KEY]
    assert data.embeddings["top_cap2"].shape == (len(state), 39)
    assert torch.equal(data.embeddings["top_cap2"], torch.from_numpy(state.astype(np.float32)))
    assert all(data.cache_hits.values())  # read, never encoded
    with get_suite("metaworld").make_env("drawer-open", cameras=("top_cap2",), image_size=32) as env:
        observation = env.reset(100000)  # the first demo's seed: the first demo frame's state
        embedded = embed_frames(encoder, [observation, observation], ("top_cap2",))
    assert len(embedded) == 1 and embedded[0].shape == (2, 39)
    np.testing.assert_allclose(embedded[0][0].numpy(), state[0], atol=1e-5)
    blind = embed_frames(ControlEncoder("blind"), [observation], ("top_cap2", "corner"))
    assert [e.tolist() for e in blind] == [[[0.0]]]  # one view whatever the cameras
    pixels = embed_frames(ControlEncoder("pixels"), [observation], ("top_cap2",))[0]
    assert pixels.shape == (1, 768) and 0.0 <= float(pixels.min()) and float(pixels.max()) <= 1.0


def test_state_and_blind_through_stp_bc(demos, tmp_path):
    """Both rows are ordinary `stp bc` runs: records labelled as controls, policy inputs state + proprio / proprio only."""
    inputs = {}
    for kind in ("state", "blind"):
        out = tmp_path / kind
        run_bc(BCConfig(encoder=kind, demos=str(demos), out=str(out), tasks=("drawer-open",), seeds=(100,),
                        protocol_overrides=_overrides(num_demos=1), workers=1 if kind == "state" else 0,
                        cache_dir=str(tmp_path / "cache"), progress=False))
        records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
        assert [r["epoch"] for r in records] == [1, 2]
        assert records[-1]["encoder"]["control"] == kind and records[-1]["encoder"]["name"] == f"{kind} (control)"
        assert [e["seed"] for e in records[-1]["episode_results"]] == [100, 101]
        # The second demo episode is held out: the policy's action error on it is recorded at every evaluation.
        assert all(r["heldout_episodes"] == 1 and r["heldout_action_error"] > 0 for r in records)
        assert records[-1]["demos"]["episodes"] == 1
        # the expert's success rate in the demo collection travels with the record (the gate's expert score)
        summary = json.loads((demos / "drawer-open" / "meta" / "stp_demos.json").read_text())
        assert records[-1]["demos"]["expert_success_rate"] == summary["tasks"]["drawer-open"]["expert_success_rate"]
        policy = load_file(out / "policies" / "drawer-open" / f"seed100-{records[-1]['run_id']}.safetensors")
        inputs[kind] = policy["input_batchnorm.weight"].shape[0]
    assert inputs == {"state": 3 * 39 + 4, "blind": 3 * 1 + 4}  # flare history of 3 + MetaWorld's 4-D proprio
    with pytest.raises(ConfigError, match="control row"):
        run_bc(BCConfig(encoder="blind", demos=str(demos), out=str(tmp_path / "ft"), finetune=True,
                        protocol_overrides=_overrides(num_demos=1), workers=1 if kind == "state" else 0, progress=False))
