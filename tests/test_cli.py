"""The `stp` command itself: subcommands declared by their modules, one config convention, and a user's
mistake as one `error:` line (a traceback only with --debug / STP_DEBUG=1)."""

import tomllib

import pytest
import torch

from conftest import ROOT, assert_one_line_error, stp
from stp.cli import command_help, main
from stp.config import load_config
from stp.registry import declared_commands, load_command


def test_commands_come_from_their_modules_declarations():
    declared = declared_commands()
    assert {"pretrain", "post-pretrain", "demos", "bc", "report", "attention", "experts", "maskvit", "demo", "benchmark",
            "sweep"} <= set(declared)
    for name in declared:  # the contract: a register(parser) whose docstring (or module's) gives the help line
        register = load_command(name)
        assert callable(register) and command_help(register), name
    result = stp("--help")
    assert result.returncode == 0 and all(name in result.stdout for name in declared)


def test_unknown_config_key(tmp_path):
    assert_one_line_error(stp("pretrain", f"run_dir={tmp_path}", "max_stepz=3"), "unknown key(s) max_stepz", "TrainConfig")


def test_wrong_type(tmp_path):
    result = stp("bc", "--encoder", "random:vit_tiny_patch16", "--demos", str(tmp_path), "workers=two")
    assert_one_line_error(result, "'workers'", "'two'", "expected int")


def test_missing_data_path(tmp_path):
    result = stp("bc", "--encoder", "random:vit_tiny_patch16", "--demos", str(tmp_path / "nowhere"), "--task", "reach",
                 "--out", str(tmp_path / "run"), "--no-progress")
    assert_one_line_error(result, "no demo dataset for task 'reach'", str(tmp_path / "nowhere"))
    result = stp("pretrain", "--data", str(tmp_path / "no_videos"), f"run_dir={tmp_path / 'pre'}", "max_steps=1")
    assert_one_line_error(result, str(tmp_path / "no_videos"))


def test_truncated_checkpoint_and_debug_traceback(tmp_path):
    good = tmp_path / "good.pth"
    torch.save({"model": {"cls_token": torch.zeros(1, 1, 192), "pos_embed": torch.zeros(1, 5, 192)}}, good)
    truncated = tmp_path / "truncated.pth"
    truncated.write_bytes(good.read_bytes()[:300])
    args = ("bc", "--encoder", str(truncated), "--demos", str(tmp_path), "--out", str(tmp_path / "run"), "--no-progress")
    assert_one_line_error(stp(*args), str(truncated), "truncated or corrupt")
    for result in (stp("--debug", *args), stp(*args, env={"STP_DEBUG": "1"})):
        assert result.returncode != 0 and "Traceback" in result.stderr and "CheckpointError" in result.stderr


def test_bugs_keep_their_traceback(monkeypatch):
    """Only the project's error types become one line; anything else is a bug and propagates."""
    import eval.bc

    def broken(config):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(eval.bc, "run_bc", broken)
    with pytest.raises(ZeroDivisionError):
        main(["bc", "--encoder", "random:vit_tiny_patch16", "--demos", "x"])


def test_flags_are_shortcuts_for_config_keys(tmp_path):
    """`--task a --task b --no-progress` and `tasks=[a, b] progress=false` load the same typed config."""
    from eval.bc import SHORTCUTS, BCConfig
    from stp.config import add_config_arguments, config_from_args
    import argparse

    parser = argparse.ArgumentParser()
    add_config_arguments(parser, "bc/default", SHORTCUTS)
    flags = config_from_args(BCConfig, parser.parse_args(
        ["--encoder", "random:vit_tiny_patch16:64", "--demos", "d", "--task", "reach", "--task", "hammer", "--seed", "3",
         "--set", "episodes=2", "--no-progress", "--finetune", "--name", "123"]))
    keys = load_config(BCConfig, "bc/default", ["encoder=random:vit_tiny_patch16:64", "demos=d", "tasks=[reach, hammer]",
                                                "seeds=[3]", "protocol_overrides=[episodes=2]", "progress=false",
                                                "finetune=true", "name='123'"])
    assert flags == keys and flags.tasks == ("reach", "hammer") and flags.name == "123" and not flags.progress
    explicit = config_from_args(BCConfig, parser.parse_args(["--encoder", "a", "--demos", "d", "--workers", "3", "workers=1"]))
    assert explicit.workers == 1  # key=value wins over the flag


# --------------------------------------------------------------------------------------------
# A CLI that explains itself: metavars, config keys in --help, --print-config, did you mean, `out`
# --------------------------------------------------------------------------------------------
CONFIG_COMMANDS = ("pretrain", "post-pretrain", "bc", "demos", "experts", "attention", "sweep", "demo")


def run_main(capsys, *argv: str) -> tuple[int, str, str]:
    """`stp ARGV` in this process: (exit status, stdout, stderr); --help / --print-config exit 0."""
    try:
        code = main(list(argv))
    except SystemExit as exit_:
        code = exit_.code
    out, err = capsys.readouterr()
    return code, out, err


def test_help_lists_config_keys_with_types_defaults_and_descriptions(capsys):
    for command in CONFIG_COMMANDS:
        code, out, _ = run_main(capsys, command, "--help")
        assert code == 0 and "config keys" in out and "SHORTCUT:" not in out, command
    _, out, _ = run_main(capsys, "pretrain", "--help")
    assert "--out RUN_DIR" in out and "--config NAME|PATH" in out and "--print-config" in out
    lines = {line.split()[0]: line for line in out.splitlines() if line.startswith("  ") and not line.lstrip().startswith("-")}
    # key, type, the value in the default config (configs/pretrain/cpu_stp.yaml), the field's description
    assert lines["max_steps"].split()[1:5] == ["int", "|", "None", "400"] and "optimizer steps" in lines["max_steps"]
    assert "float" in lines["optim.base_lr"] and "0.0015" in lines["optim.base_lr"] and "base_lr *" in lines["optim.base_lr"]
    _, out, _ = run_main(capsys, "bc", "--help")
    assert "(required)" in out.split("config keys")[1].splitlines()[1] and "--encoder ENCODER" in out


def test_print_config_prints_the_resolved_config_and_exits(capsys, tmp_path):
    import yaml

    code, out, _ = run_main(capsys, "pretrain", "--print-config", "--data", str(tmp_path), "--out", str(tmp_path / "run"),
                            "max_steps=7", "optim.base_lr=1e-3")
    cfg = yaml.safe_load(out)
    assert code == 0 and cfg["max_steps"] == 7 and cfg["optim"]["base_lr"] == 1e-3 and cfg["run_dir"] == str(tmp_path / "run")
    assert cfg["data"]["sources"] == [{"kind": "videos", "path": str(tmp_path), "manifest": None, "camera_keys": [],
                                       "repo_id": None, "fps": None, "verify_files": True}]
    assert not (tmp_path / "run").exists()  # nothing ran
    code, out, _ = run_main(capsys, "bc", "--print-config", "--encoder", "random:vit_tiny_patch16", "--demos", "d", "--task", "reach")
    assert code == 0 and yaml.safe_load(out)["tasks"] == ["reach"]


def test_out_is_every_commands_output_key_and_the_old_names_still_work(capsys, tmp_path):
    import yaml

    for argv, key in [(("pretrain", "out=a"), "run_dir"), (("pretrain", "--run-dir", "a"), "run_dir"),
                      (("demos", "--out", "a"), "root"), (("demos", "root=a"), "root"), (("experts", "out=a"), "json"),
                      (("experts", "--json", "a"), "json"), (("bc", "--out", "a", "--encoder", "e", "--demos", "d"), "out"),
                      (("attention", "--out", "a", "--encoder", "e", "--task", "reach"), "out"), (("demo", "out=a"), "out")]:
        code, out, err = run_main(capsys, argv[0], "--print-config", *argv[1:])
        assert code == 0 and yaml.safe_load(out)[key] == "a", (argv, err)


def test_did_you_mean_for_keys_tasks_and_suites(capsys, tmp_path):
    code, _, err = run_main(capsys, "pretrain", "--print-config", "max_step=3", "optim.base_lrr=1")
    assert code == 2 and "max_step (did you mean 'max_steps'?)" in err and "optim.base_lrr (did you mean 'optim.base_lr'?)" in err
    code, _, err = run_main(capsys, "demos", "--task", "hamer", "--out", str(tmp_path / "d"), "--episodes", "1")
    assert code == 2 and "'hamer' (did you mean 'hammer'?)" in err and not (tmp_path / "d").exists()
    code, _, err = run_main(capsys, "bc", "--encoder", "random:vit_tiny_patch16", "--demos", str(tmp_path), "--suite", "metawold",
                            "--out", str(tmp_path / "bc"))
    assert code == 2 and "'metawold' (did you mean 'metaworld'?)" in err
    # tasks are checked before the run folder or the encoder exists
    code, _, err = run_main(capsys, "bc", "--encoder", str(tmp_path / "missing.pth"), "--demos", str(tmp_path), "--task",
                            "drawer-opne", "--out", str(tmp_path / "bc"))
    assert code == 2 and "did you mean 'drawer-open'?" in err and not (tmp_path / "bc").exists()


def test_no_progress_everywhere(capsys):
    import yaml

    for command in ("pretrain", "post-pretrain", "bc", "demos", "experts", "demo"):
        extra = {"post-pretrain": ["--init", "x"], "bc": ["--encoder", "e", "--demos", "d"]}.get(command, [])
        code, out, err = run_main(capsys, command, "--print-config", "--no-progress", *extra)
        assert code == 0 and yaml.safe_load(out)["progress"] is False, (command, err)


def test_maskvit_no_progress(tmp_path):
    """`stp maskvit STEP --no-progress`: no bars in its training loops nor in video collection and planning."""
    import argparse

    from maskvit.cli import load_run_config, register
    from stp import progress

    parser = argparse.ArgumentParser()
    register(parser)
    cfg = load_run_config(parser.parse_args(["videos", "--no-progress", f"run_dir={tmp_path / 'mv'}"]))
    try:
        assert cfg.progress is False and cfg.train.progress is False and cfg.tokenizer_train.progress is False
        assert progress.bar(range(3)).disable
    finally:
        progress._enabled = True


def test_version(capsys):
    code, out, _ = run_main(capsys, "--version")
    assert code == 0 and out.strip() == f"stp {tomllib.loads((ROOT / 'pyproject.toml').read_text())['project']['version']}"


def test_encoder_takes_a_run_folder_and_checkpoints_latest(tmp_path):
    from stp import load_encoder
    from stp.checkpoint import save_checkpoint
    from stp.models import create_model

    run = tmp_path / "run"
    for step in (1, 2):
        model = create_model("vit_tiny_patch16", img_size=32, depth=1)
        torch.nn.init.constant_(model.cls_token, float(step))
        save_checkpoint(run / "checkpoints" / f"step_{step:08d}", model, objective="vit", step=step)
    for spec in (run, run / "checkpoints" / "latest"):
        encoder = load_encoder(str(spec))
        assert float(encoder.backbone.cls_token.flatten()[0]) == 2.0, spec


def test_progress_bars_are_off_when_the_output_is_not_a_terminal():
    from stp.progress import bar

    assert bar(range(3)).disable  # pytest captures stdout / stderr: not a terminal
    assert bar(range(3), progress=False).disable


def test_overrides_may_stand_on_both_sides_of_a_flag(capsys):
    import yaml

    code, out, err = run_main(capsys, "pretrain", "max_steps=9", "--print-config", "seed=4", "--no-progress", "seed=5")
    cfg = yaml.safe_load(out)
    assert code == 0 and (cfg["max_steps"], cfg["seed"], cfg["progress"]) == (9, 5, False), err
    code, _, err = run_main(capsys, "pretrain", "--print-config", "--no-such-flag")
    assert code == 2 and "unrecognized arguments: --no-such-flag" in err
