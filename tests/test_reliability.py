"""Reliability (docs/reliability.md): run folders are data, never code; an expected failure is one
`error:` line (exit 2); JSONL survives a kill; existing outputs are protected; no silent wrong result.
Every case goes through the real command line."""

import json
import os
import shutil
from pathlib import Path

import pytest
import torch
import yaml

from conftest import assert_one_line_error, cli, stp
from stp.config import to_dict
from stp.io import append_jsonl, read_jsonl


class WouldRunCode:
    """Unpickling this creates `marker`: what a malicious run folder would do."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


@pytest.fixture(scope="module")
def pretrain_run(video_folder, tmp_path_factory):
    """A finished 2-step tiny STP run (checkpoints at steps 1 and 2) and its config file."""
    from test_train import make_config

    from stp.pretrain import run_training

    root = tmp_path_factory.mktemp("pretrain_run")
    cfg = make_config(video_folder, root / "run", "stp", max_steps=2, checkpoint_every=1, keep_last=2, log_every=1)
    run_training(cfg)
    config = root / "run.yaml"
    config.write_text(yaml.safe_dump(to_dict(cfg)))
    return root / "run", config


def copy_run(run: Path, config: Path, tmp_path: Path) -> tuple[Path, Path]:
    shutil.copytree(run, tmp_path / "run")
    data = yaml.safe_load(config.read_text())
    data["run_dir"] = str(tmp_path / "run")
    (tmp_path / "run.yaml").write_text(yaml.safe_dump(data))
    return tmp_path / "run", tmp_path / "run.yaml"


# ------------------------------------------------------------------ 1. run folders are never unpickled
def test_a_malicious_training_state_is_refused_unread(pretrain_run, tmp_path):
    run, config = copy_run(*pretrain_run, tmp_path)
    marker = tmp_path / "pwned"
    for step in ("step_00000001", "step_00000002"):  # a crafted folder: its config.json lists no checksum
        folder = run / "checkpoints" / step
        torch.save({"optimizer": WouldRunCode(marker), "scaler": {}, "rng": [], "step": 2, "epoch": 0, "batch_in_epoch": 0},
                   folder / "training_state.pt")
        meta = json.loads((folder / "config.json").read_text())
        meta.pop("sha256")
        (folder / "config.json").write_text(json.dumps(meta))
    result = stp("pretrain", "--config", config, "--resume")
    assert_one_line_error(result, "no checkpoint of", "never unpickled")
    assert not marker.exists()
    assert "cannot resume from step_00000002" in result.stderr  # said so, then tried step 1


def test_a_malicious_tokenizer_pt_is_refused_unread(tmp_path):
    marker = tmp_path / "pwned"
    torch.save({"kind": "maskvit_tokenizer", "config": WouldRunCode(marker)}, tmp_path / "tokenizer.pt")
    result = cli("maskvit", "train", f"run_dir={tmp_path}")
    assert_one_line_error(result, "tokenizer.pt is a pickled tokenizer", "not loaded")
    assert not marker.exists()
    from maskvit.tokenizer import load_tokenizer
    from stp.errors import CheckpointError

    with pytest.raises(CheckpointError, match="never loaded"):
        load_tokenizer(tmp_path / "tokenizer.pt")
    assert not marker.exists()


def test_a_truncated_training_state_resumes_from_the_checkpoint_before_bit_exactly(pretrain_run, tmp_path):
    run, config = copy_run(*pretrain_run, tmp_path)
    from safetensors.torch import load_file

    final = load_file(run / "checkpoints" / "step_00000002" / "model.safetensors")
    state = run / "checkpoints" / "step_00000002" / "training_state.pt"
    state.write_bytes(state.read_bytes()[:200])
    result = cli("pretrain", "--config", config, "--resume")
    assert result.returncode == 0, result.stderr
    assert "cannot resume from step_00000002" in result.stderr and "checksum mismatch" in result.stderr
    again = load_file(run / "checkpoints" / "step_00000002" / "model.safetensors")
    assert all(torch.equal(final[k], again[k]) for k in final)
    assert [r["step"] for r in read_jsonl(run / "metrics.jsonl")] == [1, 2, 2]


def test_an_unreadable_pth_names_the_problem_without_a_weights_only_hint(tmp_path):
    empty = tmp_path / "empty.pth"
    empty.write_bytes(b"")
    result = cli("bc", "--encoder", empty, "--demos", tmp_path, "--out", tmp_path / "out", "--no-progress")
    assert_one_line_error(result, str(empty), "the file is empty")
    assert "weights_only" not in result.stderr
    torch.save({"model": {"w": torch.zeros(1)}, "args": WouldRunCode(tmp_path / "pwned")}, tmp_path / "evil.pth")
    result = cli("bc", "--encoder", tmp_path / "evil.pth", "--demos", tmp_path, "--out", tmp_path / "out", "--no-progress")
    assert_one_line_error(result, "never unpickled")
    assert "weights_only=False" not in result.stderr and not (tmp_path / "pwned").exists()


# ------------------------------------------------------------------ 4. existing outputs are protected
def test_pretrain_refuses_a_run_folder_with_checkpoints(pretrain_run, tmp_path):
    run, config = copy_run(*pretrain_run, tmp_path)
    before = sorted(p.name for p in (run / "checkpoints").iterdir())
    assert_one_line_error(cli("pretrain", "--config", config), "already has checkpoints", "--resume", "--overwrite")
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == before
    result = cli("pretrain", "--config", config, "--overwrite", "max_steps=1")
    assert result.returncode == 0, result.stderr
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["step_00000001"]
    assert f"checkpoint: {run / 'checkpoints' / 'step_00000001'}" in result.stdout
    assert [r["step"] for r in read_jsonl(run / "metrics.jsonl")] == [1]  # the old run's metrics went with it


def test_post_pretrain_resume_with_another_init_is_refused(pretrain_run, tmp_path):
    run, config = copy_run(*pretrain_run, tmp_path)
    init = run / "checkpoints" / "step_00000001"
    result = cli("post-pretrain", "--config", config, "--init", init, "--resume")
    assert_one_line_error(result, "init_from=None", str(init), "--overwrite")


def test_checkpoints_are_checksummed_and_respect_the_umask(pretrain_run, tmp_path):
    run, _ = copy_run(*pretrain_run, tmp_path)
    folder = run / "checkpoints" / "step_00000002"
    assert (folder.stat().st_mode & 0o777) == 0o777 & ~_umask()
    assert ((folder / "model.safetensors").stat().st_mode & 0o777) == 0o666 & ~_umask()
    weights = folder / "model.safetensors"
    data = bytearray(weights.read_bytes())
    data[-10] ^= 0x01  # one flipped bit in a tensor
    weights.write_bytes(bytes(data))
    result = cli("bc", "--encoder", folder, "--demos", tmp_path, "--out", tmp_path / "out", "--no-progress")
    assert_one_line_error(result, "checksum mismatch", str(weights))


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


# ------------------------------------------------------------------ 3. JSONL survives a kill
def test_append_jsonl_repairs_a_cut_last_line(tmp_path):
    path = tmp_path / "results.jsonl"
    append_jsonl(path, {"a": 1})
    with path.open("a") as handle:
        handle.write('{"a": 2, "cut')  # a writer killed mid-record
    append_jsonl(path, {"a": 3})
    assert path.read_text() == '{"a": 1}\n{"a": 3}\n'
    assert read_jsonl(path) == [{"a": 1}, {"a": 3}]


# ------------------------------------------------------------------ demos, bc: one tiny MetaWorld dataset
@pytest.fixture(scope="module")
def reach_demos(tmp_path_factory):
    """One kept MetaWorld reach episode (6 steps, 32 px top_cap2 frames as AV1 video: SVT-AV1 needs more than 16 px)."""
    from eval.collect import collect_demos

    root = tmp_path_factory.mktemp("reach") / "reach"
    collect_demos("metaworld", "reach", root, num_episodes=1, cameras=("top_cap2",), image_size=32, horizon=6,
                  keep_failed=True, progress=False, video=True)
    return root


BC_TINY = ("--set", "image_size=32", "--set", "num_demos=1", "--set", "episodes=1", "--set", "horizon=3",
           "--set", "bc_epochs=1", "--set", "bc_eval_every=1", "--set", "cameras=[top_cap2]", "--seed", "100",
           "--workers", "0", "--no-progress")


@pytest.mark.parametrize("case", ["unknown task", "task not in the demos", "out is a file"])
def test_bc_input_errors_come_before_any_folder(reach_demos, tmp_path, case):
    out, task, fragments = tmp_path / "out", "reach", ()
    if case == "unknown task":
        task, fragments = "reech", ("unknown metaworld task(s) 'reech' (did you mean 'reach'?)",)
    elif case == "task not in the demos":
        task, fragments = "drawer-open", (str(reach_demos), "no demos of task 'drawer-open'", "'reach'")
    else:
        out.write_text("not a folder")
        fragments = (str(out), "is a file")
    result = cli("bc", "--encoder", "random:vit_tiny_patch16", "--demos", reach_demos, "--task", task, "--out", out, *BC_TINY)
    assert_one_line_error(result, *fragments)
    assert out.is_file() if case == "out is a file" else not out.exists()


def test_bc_timm_cnn_with_encoder_image_size_two_runs_into_one_out(reach_demos, tmp_path):
    """A timm ResNet through timm-model (no img_size), encoder_options.image_size, the upscale warning, and two
    concurrent `stp bc` into one --out: the lock serialises them, so every record is written once."""
    import subprocess
    import sys

    import timm
    from safetensors.torch import save_file

    from conftest import ROOT

    weights = tmp_path / "resnet10t.safetensors"
    save_file({k: v.contiguous() for k, v in timm.create_model("resnet10t", num_classes=0).state_dict().items()}, weights)
    args = [sys.executable, "-m", "stp.cli", "bc", "--encoder", f"timm-model:{weights}", "--demos", reach_demos, "--task", "reach",
            "--out", tmp_path / "out", "encoder_options={model: resnet10t, image_size: 128}", f"cache_dir={tmp_path / 'cache'}", *BC_TINY]
    runs = [subprocess.Popen([str(a) for a in args], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for _ in range(2)]
    outputs = [run.communicate(timeout=600) for run in runs]
    assert [run.returncode for run in runs] == [0, 0], outputs
    records = read_jsonl(tmp_path / "out" / "results.jsonl")
    assert [(r["epoch"], r["final"]) for r in records] == [(1, True)]  # once, not twice
    assert records[0]["encoder"]["image_size"] == 128 and records[0]["encoder"]["settings"]["model"] == "resnet10t"
    assert any("upscaled 4x" in err for _, err in outputs)
    assert any("complete in" in err or "waiting for another process" in err for _, err in outputs)
    policies = list((tmp_path / "out" / "policies" / "reach").iterdir())
    assert [p.name for p in policies] == [f"seed100-{records[0]['run_id']}.safetensors"]


@pytest.mark.parametrize("damage", ["missing parquet", "truncated parquet", "truncated video"])
def test_a_damaged_dataset_names_the_file_even_with_a_warm_cache(reach_demos, tmp_path, damage):
    demos = tmp_path / "reach"
    shutil.copytree(reach_demos, demos)
    args = ("bc", "--encoder", "random:vit_tiny_patch16", "--demos", demos, "--task", "reach", "--set", "encoder_image_size=32",
            f"cache_dir={tmp_path / 'cache'}", *BC_TINY)
    if damage == "truncated video":  # warm the embedding cache first
        assert cli(*args, "--out", tmp_path / "warm").returncode == 0
    files = sorted((demos / ("videos" if "video" in damage else "data")).rglob("*.mp4" if "video" in damage else "*.parquet"))
    if damage == "missing parquet":
        files[0].unlink()
    else:
        files[0].write_bytes(files[0].read_bytes()[: files[0].stat().st_size // 2])
    result = cli(*args, "--out", tmp_path / "out")
    assert_one_line_error(result, files[0].name)
    assert "huggingface" not in result.stderr.lower()


@pytest.mark.parametrize("override, fragment", [
    ("--camera nocam", "unknown MetaWorld camera 'nocam'"),
    ("--image-size 0", "image_size must be >= 1, got 0"),
    ("--horizon 0", "horizon must be >= 1, got 0"),
    ("--horizon 1", "kept no episode"),
])
def test_demos_bad_settings(tmp_path, override, fragment):
    root = tmp_path / "d"
    result = cli("demos", "--suite", "metaworld", "--task", "reach", "--root", root, "--episodes", "1", "--image-size", "16",
                 "--horizon", "4", *override.split())
    assert_one_line_error(result, fragment)
    assert not (root / "reach").exists()  # no dataset (a `.partial` work folder for a resume may stay beside it)


def test_demos_overwrite_replaces_only_a_dataset(reach_demos, tmp_path):
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "notes.txt").write_text("keep me")
    plain = tmp_path / "plain"
    plain.write_text("keep me too")
    base = ("demos", "--suite", "metaworld", "--task", "reach", "--episodes", "1", "--image-size", "32", "--horizon", "6",
            "--camera", "top_cap2", "--keep-failed", "--overwrite")
    for root, kind in ((folder, "a folder of other files"), (plain, "a file")):
        result = cli(*base, "--root", root, "video=true", "one_dataset=true")
        assert_one_line_error(result, str(root), kind, "--overwrite replaces only a dataset")
    assert (folder / "notes.txt").read_text() == "keep me" and plain.read_text() == "keep me too"
    root = tmp_path / "reach"
    shutil.copytree(reach_demos, root)
    (tmp_path / "reach.old").mkdir()
    (tmp_path / "reach.old" / "mine.txt").write_text("a user's folder")
    assert cli(*base, "--root", root, "video=true", "one_dataset=true", "action_noise=0.1").returncode == 0
    assert (tmp_path / "reach.old" / "mine.txt").read_text() == "a user's folder"
    assert json.loads((root / "meta" / "stp_demos.json").read_text())["spec"]["action_noise"] == 0.1


# ------------------------------------------------------------------ 2. other expected failures are one line
def test_config_base_missing_cyclic_and_unknown_model(tmp_path):
    (tmp_path / "a.yaml").write_text("_base_: b.yaml\n")
    (tmp_path / "b.yaml").write_text("_base_: a.yaml\n")
    (tmp_path / "c.yaml").write_text("_base_: nowhere.yaml\n")
    assert_one_line_error(cli("pretrain", "--config", tmp_path / "a.yaml"), "makes a cycle")
    assert_one_line_error(cli("pretrain", "--config", tmp_path / "c.yaml"), "_base_ 'nowhere.yaml' not found")
    assert_one_line_error(cli("pretrain", f"run_dir={tmp_path / 'r'}", "model.name=vit_huger_patch16"), "unknown model name 'vit_huger_patch16'")
    assert_one_line_error(cli("pretrain", f"run_dir={tmp_path / 'r'}", "max_steps=-40"), "max_steps must be >= 1, got -40")
    assert_one_line_error(cli("experts", "--episodes", "0"), "episodes must be >= 1, got 0")


@pytest.mark.parametrize("command", ["pretrain", "maskvit", "attention", "demo"])
def test_an_output_folder_that_is_a_file(video_folder, tmp_path, command):
    target = tmp_path / "taken"
    target.write_text("a file")
    args = {
        "pretrain": ("pretrain", "--data", video_folder, f"run_dir={target}", "max_steps=1"),
        "maskvit": ("maskvit", "train", f"run_dir={target}"),
        "attention": ("attention", "--encoder", "random:vit_tiny_patch16", "--task", "reach", "--out", target),
        "demo": ("demo", f"out={target}"),
    }[command]
    assert_one_line_error(cli(*args), str(target), "is a file")
    assert target.read_text() == "a file"


def test_attention_and_maskvit_bad_arguments(reach_demos, tmp_path):
    out = ("--out", tmp_path / "att", "--encoder-image-size", "32")
    assert_one_line_error(cli("attention", "--encoder", "random:vit_tiny_patch16", "--task", "reech", *out), "unknown metaworld task(s) 'reech'")
    assert_one_line_error(cli("attention", "--encoder", "random:vit_tiny_patch16", "--dataset", reach_demos, "--frames", "999", *out),
                          "no frames [999]")
    assert_one_line_error(cli("attention", "--encoder", "random:vit_tiny_patch16", "--dataset", reach_demos, "layer=40", *out),
                          "layer 40 is out of range", "12 blocks")
    wrong = tmp_path / "wrong.safetensors"
    from safetensors.torch import save_file

    save_file({"w": torch.zeros(1)}, wrong)
    assert_one_line_error(cli("maskvit", "predict", "--checkpoint", wrong, f"run_dir={tmp_path / 'mv'}"), "not a MaskViT checkpoint")


def test_sweep_prints_the_failed_jobs_error(tmp_path):
    result = cli("sweep", "--demos", tmp_path / "nowhere", "--out", tmp_path / "sweep", "--task", "reach", "--seed", "100",
                 "encoders=[{spec: 'random:vit_tiny_patch16', name: r}]", "executor=local")
    assert result.returncode == 1
    failed = [line for line in result.stdout.splitlines() if line.startswith("failed: ")]
    assert len(failed) == 1 and "DataError: no demo dataset for task 'reach'" in failed[0] and "log " in failed[0], result.stdout


@pytest.mark.skipif(not Path("/sys/kernel").is_dir(), reason="needs sysfs: folders nobody may write into, root included")
def test_a_read_only_output_folder(video_folder, tmp_path):
    from PIL import Image

    Image.new("RGB", (32, 32), (200, 40, 40)).save(tmp_path / "a.png")
    result = cli("attention", "--encoder", "random:vit_tiny_patch16", "--images", tmp_path / "a.png", "--encoder-image-size", "32",
                 "--out", "/sys/kernel")
    assert_one_line_error(result, "/sys/kernel")
    result = cli("pretrain", "--data", video_folder, "run_dir=/sys/stp_run", "max_steps=1")
    assert_one_line_error(result, "/sys/stp_run", "cannot create it")


# ------------------------------------------------------------------ stp report: its input
@pytest.fixture(scope="module")
def bc_results(reach_demos, tmp_path_factory):
    """The results.jsonl of one tiny `stp bc` run (one final record)."""
    out = tmp_path_factory.mktemp("bc_results")
    result = cli("bc", "--encoder", "random:vit_tiny_patch16", "--name", "random", "--demos", reach_demos, "--task", "reach",
                 "--out", out, "--set", "encoder_image_size=32", f"cache_dir={out / 'cache'}", *BC_TINY)
    assert result.returncode == 0, result.stderr
    return out / "results.jsonl"


@pytest.mark.parametrize("case", ["cut last line", "garbage line", "non-object line", "missing keys", "empty file",
                                  "missing file", "unknown baseline", "out is a file"])
def test_report_input_problems(bc_results, tmp_path, case, caplog):
    path = tmp_path / "results.jsonl"
    good = bc_results.read_text()
    args, fragments = [], ()
    if case == "cut last line":
        path.write_text(good + good.splitlines()[0][:40])
    elif case == "garbage line":
        path.write_text("not json at all\n" + good)
        fragments = (f"{path}:1", "not valid JSON")
    elif case == "non-object line":
        path.write_text(good + "[1, 2]\n")
        fragments = (f"{path}:2", "not a JSON object")
    elif case == "missing keys":
        path.write_text(json.dumps({"run_id": "x"}) + "\n")
        fragments = (f"{path}:1", "lacks field")
    elif case == "empty file":
        path.write_text("")
        fragments = (str(path), "no records")
    elif case == "missing file":
        fragments = (str(path), "not found")
    elif case == "unknown baseline":
        path.write_text(good)
        args, fragments = ["--baseline", "nobody"], ("--baseline 'nobody'", "random")
    else:
        path.write_text(good)
        (tmp_path / "report").write_text("a file")
        fragments = (str(tmp_path / "report"), "is a file")
    result = cli("report", path, "--out", tmp_path / "report", *args)
    if case == "cut last line":
        assert result.returncode == 0, result.stderr
        assert "skipping the cut last line 2" in result.stderr + caplog.text  # caplog: pytest holds the log records
        assert (tmp_path / "report" / "report.md").is_file()
    else:
        assert_one_line_error(result, *fragments)
