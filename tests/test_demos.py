"""Demo collection into real LeRobot datasets: round trip, success filtering, resume, corpus."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from eval import collect, corpus
from eval.collect import collect_demos
from eval.episode import rollout_expert
from eval.suites import get_suite
from eval.suites.base import DEMO_BASE_SEED
from eval.suites.metaworld import EVALUATION_TASKS
from stp.data.corpus import default_corpus_root
from stp.config import load_config
from stp.data.lerobot import open_dataset
from stp.errors import DataError

SIZE = 32
TASK = "hammer"  # its expert first succeeds after 60-70 steps


def expert_success(task, seeds, horizon):
    """Success at the last step of each seed's expert rollout, measured without rendering."""
    suite = get_suite("metaworld")
    with suite.make_env(task, cameras=()) as env:
        expert = suite.make_expert(env)
        return {seed: rollout_expert(env, expert, seed, horizon, record=False)[1]["success"] for seed in seeds}


def read(root):
    dataset = open_dataset(root)
    table = dataset.hf_dataset.with_format("numpy")[:]
    return dataset, table


@pytest.fixture(scope="module")
def hammer_demos(tmp_path_factory):
    """Two kept episodes of hammer over a horizon that some seeds fail (only successes are kept)."""
    root = tmp_path_factory.mktemp("demos") / "hammer"
    summary = collect_demos("metaworld", TASK, root, num_episodes=2, base_seed=100, image_size=SIZE, horizon=66, progress=False)
    return root, summary


def test_round_trip_through_lerobot(hammer_demos):
    root, summary = hammer_demos
    dataset, table = read(root)
    assert dataset.num_episodes == 2 == summary["episodes"]
    assert dataset.fps == 80 and dataset.num_frames == 2 * 66 == summary["frames"]
    features = dataset.meta.features
    assert features["observation.images.top_cap2"]["dtype"] == "image"
    assert tuple(features["observation.images.top_cap2"]["shape"]) == (SIZE, SIZE, 3)
    assert tuple(features["observation.state"]["shape"]) == (4,)
    assert tuple(features["observation.environment_state"]["shape"]) == (39,)
    assert tuple(features["action"]["shape"]) == (4,)
    for key in ("next.reward", "next.success", "episode_seed"):
        assert key in features
    assert list(dataset.meta.tasks.index) == [TASK]
    np.testing.assert_allclose(table["observation.state"], table["observation.environment_state"][:, :4])
    ends = np.flatnonzero(np.diff(table["episode_index"].ravel()) != 0).tolist() + [len(table["episode_index"]) - 1]
    assert all(bool(table["next.success"].ravel()[end]) for end in ends)  # kept episodes succeed at the end
    assert (root / "meta" / "stp_demos.json").is_file() and not root.with_name("hammer.partial").exists()


def test_frames_match_a_fresh_rollout(hammer_demos):
    """The stored first frame, state and actions equal a re-run of the expert from the stored seed."""
    root, _ = hammer_demos
    dataset, table = read(root)
    seed = int(table["episode_seed"].ravel()[0])
    suite = get_suite("metaworld")
    with suite.make_env(TASK, cameras=("top_cap2",), image_size=SIZE) as env:
        expert = suite.make_expert(env)
        frames, _ = rollout_expert(env, expert, seed, horizon=66)
    first = dataset[0]["observation.images.top_cap2"]  # (3, H, W) float in [0, 1]
    np.testing.assert_array_equal((first.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8), frames["image.top_cap2"][0])
    np.testing.assert_allclose(table["observation.environment_state"][:66], frames["state"])
    np.testing.assert_allclose(table["action"][:66], frames["action"])


def test_only_successful_episodes_are_kept(hammer_demos):
    _, summary = hammer_demos
    info = summary["tasks"][TASK]
    attempted = list(range(100, 100 + info["attempted"]))
    success = expert_success(TASK, attempted, horizon=66)
    expected = [seed for seed in attempted if success[seed]][:2]
    assert info["seeds"] == expected
    assert info["expert_success_rate"] == pytest.approx(np.mean(list(success.values())))


def test_keep_failed_keeps_every_episode(tmp_path):
    summary = collect_demos("metaworld", "drawer-open", tmp_path / "d", num_episodes=2, image_size=SIZE, horizon=10,
                            keep_failed=True, progress=False)
    dataset, table = read(tmp_path / "d")
    assert dataset.num_episodes == 2 and summary["tasks"]["drawer-open"]["expert_success_rate"] == 0.0
    # Default seeds: the protocol's demo_base_seed, far from every evaluation seed.
    assert sorted(set(table["episode_seed"].ravel().tolist())) == [DEMO_BASE_SEED, DEMO_BASE_SEED + 1]


def test_no_success_is_a_clear_error(tmp_path):
    with pytest.raises(DataError, match="kept no episode"):
        collect_demos("metaworld", "drawer-open", tmp_path / "d", num_episodes=1, image_size=SIZE, horizon=5,
                      max_attempts=2, progress=False)
    assert not (tmp_path / "d" / "meta" / "info.json").exists()


def test_open_dataset_error_names_the_folder(tmp_path):
    with pytest.raises(DataError, match="info.json"):
        open_dataset(tmp_path / "missing")
    assert not (tmp_path / "missing").exists()


def test_existing_dataset_is_not_overwritten(hammer_demos):
    root, summary = hammer_demos
    info = (root / "meta" / "info.json").read_text()
    # The same command again (a resumed pipeline): the finished dataset is reused as it is.
    again = collect_demos("metaworld", TASK, root, num_episodes=2, base_seed=100, image_size=SIZE, horizon=66, progress=False)
    assert again["tasks"] == summary["tasks"] and (root / "meta" / "info.json").read_text() == info
    # Other settings: refused, never silently reused or replaced.
    with pytest.raises(FileExistsError, match="other settings.*overwrite"):
        collect_demos("metaworld", TASK, root, num_episodes=1, image_size=SIZE, horizon=66, progress=False)


def test_interrupted_collection_resumes(tmp_path):
    """Episodes finished before an interruption are reused; the result equals a fresh run."""
    root = tmp_path / "resumed"
    render = collect.RenderConfig()
    spec = collect.CollectionSpec("metaworld", ("top_cap2",), SIZE, render.resolve("metaworld"), render.version("metaworld"), 0.0, 12, None)
    episodes = root.with_name("resumed.partial") / "episodes"
    episodes.mkdir(parents=True)
    (episodes.parent / collect.SPEC_FILE).write_text(json.dumps(spec.as_dict(), sort_keys=True))
    worker = collect._Worker(spec, episodes, keep_failed=True)
    worker.run("reach", DEMO_BASE_SEED)  # what a killed run had finished
    worker.close()
    (episodes / "reach" / f"{DEMO_BASE_SEED + 1}.npz.tmp").write_bytes(b"half-written")  # and what it was writing
    assert not (root / "meta" / "info.json").exists()
    summary = collect_demos("metaworld", "reach", root, num_episodes=2, image_size=SIZE, horizon=12, keep_failed=True,
                            progress=False)
    assert summary["resumed_episodes"] == 1 and summary["tasks"]["reach"]["seeds"] == [DEMO_BASE_SEED, DEMO_BASE_SEED + 1]
    fresh = collect_demos("metaworld", "reach", tmp_path / "fresh", num_episodes=2, image_size=SIZE, horizon=12,
                          keep_failed=True, progress=False)
    assert fresh["resumed_episodes"] == 0
    _, a = read(root)
    _, b = read(tmp_path / "fresh")
    np.testing.assert_array_equal(a["observation.environment_state"], b["observation.environment_state"])
    np.testing.assert_array_equal(a["action"], b["action"])


def test_corpus_excludes_the_evaluation_tasks():
    tasks = corpus.corpus_tasks()
    held = corpus.held_out_tasks()
    assert not set(tasks) & held
    assert {"disassemble", "drawer-close", "button-press-topdown-wall"} <= held
    available = get_suite("metaworld").available_tasks()
    assert set(tasks) <= set(available) and len(tasks) >= 10
    with pytest.raises(ValueError, match="evaluation tasks"):
        corpus.build_corpus("/nonexistent", tasks=["reach", "hammer"])


def test_tiny_corpus_build_and_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("STP_CACHE", str(tmp_path / "cache"))
    assert default_corpus_root() == tmp_path / "cache" / "corpus" / "metaworld-v1"
    root = tmp_path / "corpus"
    summary = corpus.build_corpus(root, tasks=["reach", "door-open"], episodes=1, horizon=15, image_size=SIZE,
                                 workers=1, progress=False)
    dataset, table = read(root)
    assert dataset.num_episodes == 2 and summary["spec"]["action_noise"] == corpus.CORPUS_NOISE
    assert set(dataset.meta.tasks.index) == {"reach", "door-open"}
    assert not set(dataset.meta.tasks.index) & set(EVALUATION_TASKS)
    info = root / "meta" / "info.json"
    stamp = info.stat().st_mtime_ns
    assert corpus.ensure_corpus(root) == root.resolve() and info.stat().st_mtime_ns == stamp  # cached, not rebuilt


def test_stp_demos_command(tmp_path):
    from stp.cli import main

    code = main(["demos", "--task", "reach", "--root", str(tmp_path / "cli"), "--episodes", "1", "--image-size",
                 str(SIZE), "--horizon", "8", "--keep-failed", "--camera", "top_cap2", "--camera", "corner"])
    assert code == 0
    dataset = open_dataset(tmp_path / "cli" / "reach")  # one dataset per task under --root / --out, one task too
    assert {"observation.images.top_cap2", "observation.images.corner"} <= set(dataset.meta.features)
    assert dataset.num_frames == 8


@pytest.mark.slow
def test_two_workers_write_the_same_dataset_as_one(tmp_path):
    kwargs = dict(num_episodes=2, image_size=SIZE, horizon=20, keep_failed=True, action_noise=0.2, progress=False)
    collect_demos("metaworld", ["reach", "push"], tmp_path / "one", workers=1, **kwargs)
    collect_demos("metaworld", ["reach", "push"], tmp_path / "two", workers=2, **kwargs)
    _, a = read(tmp_path / "one")
    _, b = read(tmp_path / "two")
    for key in ("observation.environment_state", "action", "episode_seed", "task_index"):
        np.testing.assert_array_equal(a[key], b[key])


@pytest.mark.slow
def test_killed_run_leaves_no_dataset_and_resumes(tmp_path):
    root = tmp_path / "killed"
    command = [sys.executable, "-m", "stp.cli", "demos", "--task", "reach", "--root", str(root), "one_dataset=true", "--episodes", "6",
               "--image-size", str(SIZE), "--horizon", "40", "--keep-failed"]
    process = subprocess.Popen(command, cwd=Path(__file__).resolve().parents[1], stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL, start_new_session=True)
    markers = root.with_name("killed.partial") / "episodes" / "reach"
    deadline = time.monotonic() + 240
    while not (markers.is_dir() and list(markers.glob("*.json"))) and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    assert not (root / "meta" / "info.json").exists()
    done = len(list(markers.glob("*.json")))
    assert 1 <= done < 6
    summary = collect_demos("metaworld", "reach", root, num_episodes=6, image_size=SIZE, horizon=40, keep_failed=True,
                            progress=False)
    assert summary["resumed_episodes"] == done and open_dataset(root).num_episodes == 6


def test_frames_above_128_px_are_stored_losslessly_by_default(tmp_path):
    """The frames BC embeds are the frames the rollouts render: PNG at any size, read back bit for bit."""
    from eval.features import iter_frames

    collect_demos("metaworld", "reach", tmp_path / "png", num_episodes=1, image_size=136, horizon=6, keep_failed=True,
                  progress=False)
    dataset = open_dataset(tmp_path / "png")
    assert dataset.meta.features["observation.images.top_cap2"]["dtype"] == "image"
    seed = int(dataset.hf_dataset.with_format("numpy")[0]["episode_seed"].reshape(-1)[0])
    suite = get_suite("metaworld")
    with suite.make_env("reach", cameras=("top_cap2",), image_size=136) as env:
        frames, _ = rollout_expert(env, suite.make_expert(env), seed, horizon=6)
    stored = np.concatenate(list(iter_frames(dataset, "top_cap2")))
    assert stored.shape == (6, 136, 136, 3)
    np.testing.assert_array_equal(stored, frames["image.top_cap2"])
    assert json.loads((tmp_path / "png" / "meta" / "stp_demos.json").read_text())["storage"] == "png"


@pytest.mark.slow
def test_video_storage_only_when_asked(tmp_path):
    """`video=True`: frames go to a video (LeRobot's default codec, lossy) and decode with pyav."""
    collect_demos("metaworld", "reach", tmp_path / "v", num_episodes=1, image_size=136, horizon=6, keep_failed=True,
                  progress=False, video=True)
    dataset = open_dataset(tmp_path / "v")
    assert dataset.meta.features["observation.images.top_cap2"]["dtype"] == "video"
    suite = get_suite("metaworld")
    with suite.make_env("reach", cameras=("top_cap2",), image_size=136) as env:
        frames, _ = rollout_expert(env, suite.make_expert(env), DEMO_BASE_SEED, horizon=6)
    decoded = dataset[3]["observation.images.top_cap2"].permute(1, 2, 0).numpy() * 255
    assert decoded.shape == (136, 136, 3)
    assert np.abs(decoded - frames["image.top_cap2"][3]).mean() < 8  # lossy codec, same picture
    assert json.loads((tmp_path / "v" / "meta" / "stp_demos.json").read_text())["storage"] == "video"


def test_root_that_is_not_a_dataset_is_refused(tmp_path):
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="not a demo dataset"):
        collect_demos("metaworld", "reach", tmp_path / "busy", num_episodes=1, image_size=SIZE, horizon=4,
                      keep_failed=True, progress=False)
    (tmp_path / "empty").mkdir()
    collect_demos("metaworld", "reach", tmp_path / "empty", num_episodes=1, image_size=SIZE, horizon=4,
                  keep_failed=True, progress=False)
    assert open_dataset(tmp_path / "empty").num_frames == 4


@pytest.mark.slow
def test_experts_run_in_the_collection_pool():
    """`stp experts` rolls its episodes out in the demo collection's pool: 2 workers measure what 1 does."""
    from eval.experts.evaluate import ExpertsConfig, evaluate_experts

    def measured(workers):
        (record,) = evaluate_experts(ExpertsConfig("metaworld", ("reach",), episodes=3, base_seed=100, horizon=30,
                                                   workers=workers, progress=False))
        return {k: v for k, v in record.items() if k != "seconds_per_episode"}

    one = measured(1)
    assert one == measured(2) and one["episodes"] == 3 and 0 <= one["success_rate"] <= 1


def test_episode_loop_gives_a_goal_image():
    """`stop_after_success=0, keep_last=True`: the episode ends at the first success and hands back the
    observation after that step (what a goal image is), which the recorded frames do not hold."""
    suite = get_suite("metaworld")
    with suite.make_env("reach", cameras=("top_cap2",), image_size=SIZE) as env:
        expert = suite.make_expert(env)
        frames, info = rollout_expert(env, expert, 100, horizon=200, stop_after_success=0, keep_last=True)
        last = info["last_observation"]
        assert info["success"] and last.success and info["length"] == info["first_success"] + 1
        assert frames["action"].shape[0] == info["length"] and not frames["success"][:-1].any() and frames["success"][-1]
        assert last.images["top_cap2"].shape == (SIZE, SIZE, 3)
        assert not np.array_equal(last.images["top_cap2"], frames["image.top_cap2"][-1])  # one step later


def test_first_use_announces_the_corpus_build_with_its_path_and_time(tmp_path, monkeypatch, capsys):
    real = corpus.build_corpus  # the real build, at a tiny size
    monkeypatch.setattr(corpus, "build_corpus", lambda root, workers: real(root, tasks=["reach"], episodes=1, horizon=8,
                                                                            image_size=SIZE, workers=1, progress=False))
    root = tmp_path / "corpus"
    assert corpus.ensure_corpus(root) == root.resolve()
    err = capsys.readouterr().err
    assert f"building the default pre-training corpus in {root.resolve()}" in err and "min on 2 CPU cores" in err


def test_noise_free_labels_record_the_expert_action_while_the_noisy_one_runs(tmp_path):
    """DART: with noise_free_labels the same noisy episode is executed, and its label is the expert's action
    before the noise: label + the seeded noise gives back the plain dataset's executed action."""
    noise, seed = 0.3, 5000
    kwargs = dict(num_episodes=1, base_seed=seed, image_size=16, horizon=15, keep_failed=True, action_noise=noise,
                  progress=False)
    collect_demos("metaworld", ["reach"], tmp_path / "executed", **kwargs)
    collect_demos("metaworld", ["reach"], tmp_path / "labels", noise_free_labels=True, **kwargs)
    _, executed = read(tmp_path / "executed")
    dataset, labels = read(tmp_path / "labels")
    np.testing.assert_array_equal(executed["observation.environment_state"], labels["observation.environment_state"])
    assert not np.allclose(executed["action"], labels["action"])
    rng = np.random.default_rng(seed)  # MetaWorldExpert.reset's noise stream
    draws = np.stack([rng.normal(0.0, noise, size=4).astype(np.float32) for _ in range(len(labels["action"]))])
    inside = np.abs(labels["action"]) < 1.0  # the label is clipped; the noise is added to the unclipped action
    assert inside.mean() > 0.5
    np.testing.assert_allclose(executed["action"][inside], np.clip(labels["action"] + draws, -1.0, 1.0)[inside], atol=1e-6)
    spec = json.loads((tmp_path / "labels" / "meta" / "stp_demos.json").read_text())["spec"]
    assert spec["noise_free_labels"] is True
    assert "noise_free_labels" not in json.loads((tmp_path / "executed" / "meta" / "stp_demos.json").read_text())["spec"]


def test_noise_free_labels_refuse_an_expert_without_a_label():
    from eval.suites.base import Expert

    class Unlabelled(Expert):  # acts, but never says what it would do without its noise
        def reset(self, seed):
            pass

        def act(self, observation):
            return np.zeros(4, dtype=np.float32)

    suite = get_suite("metaworld")
    with suite.make_env("reach", cameras=()) as env:
        with pytest.raises(ValueError, match="Unlabelled sets no `label`"):
            rollout_expert(env, Unlabelled(), 0, 3, noise_free_labels=True)
        _, info = rollout_expert(env, Unlabelled(), 0, 3)  # the executed action needs no label
        assert info["length"] == 3


def test_demo_noise_defaults_to_the_protocol():
    """A profile's demo recipe (e.g. the kitchen's DART demos) is the default of `stp demos`; options override it."""
    from eval.collect import DemoOptions, plan_collection
    from eval.suites.base import SuiteProtocol

    protocol = load_config(SuiteProtocol, get_suite("metaworld").protocol_source("cpu"),
                           ["demo_action_noise=0.1", "demo_noise_free_labels=true"])
    spec = plan_collection("metaworld", "reach", DemoOptions(protocol=protocol)).spec
    assert (spec.action_noise, spec.noise_free_labels) == (0.1, True)
    spec = plan_collection("metaworld", "reach", DemoOptions(protocol=protocol, action_noise=0.0, noise_free_labels=False)).spec
    assert (spec.action_noise, spec.noise_free_labels) == (0.0, False)
    plain = plan_collection("metaworld", "reach", DemoOptions()).spec  # MetaWorld's cpu profile: noise-free demos
    assert (plain.action_noise, plain.noise_free_labels) == (0.0, False)
    with pytest.raises(ValueError, match="demo_action_noise must be >= 0"):
        load_config(SuiteProtocol, get_suite("metaworld").protocol_source("cpu"), ["demo_action_noise=-1"])
