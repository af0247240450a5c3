"""The CPU benchmark (eval/benchmark/): its rules, and the whole chain at tiny sizes (configs/benchmark/smoke.yaml)."""

from __future__ import annotations

import dataclasses
import json
import math
import re

import numpy as np
import pytest

from eval.benchmark import (
    STAGE_LOG, Z95, BenchmarkConfig, CorpusPart, check_corpus, episodes_for, run_benchmark, same_images, size_episodes,
)
from eval.records import BCRecord, Episode, write_record
from eval.suites.base import get_suite
from eval.suites.motions import RandomMotion, split_task
from stp.config import load_config
from stp.errors import ConfigError, DataError
from stp.io import read_jsonl


def smoke(tmp_path, *overrides: str) -> BenchmarkConfig:
    return load_config(BenchmarkConfig, "benchmark/smoke", [f"out={tmp_path / 'bench'}", *overrides])


def test_episodes_for_meets_the_half_width_target():
    # Success rates near 0.5: per-episode std 50 points; 5 tasks x 3 seeds; target +-10 points.
    episodes = episodes_for(50.0, tasks=5, seeds=3, half_width=10.0)
    assert episodes == math.ceil(2 * (Z95 * 50 / 10) ** 2 / 15) == 13
    half = lambda n: Z95 * math.sqrt(2 * 50.0**2 / (5 * 3 * n))  # noqa: E731
    assert half(episodes) <= 10.0 < half(episodes - 1)
    assert episodes_for(0.0, 5, 3, 10.0) == 1  # a floor with no variance needs one episode


def test_sizing_takes_the_largest_pooled_std_of_the_pilot_rows(tmp_path):
    """MetaWorld: the floor fails task a always and solves b on 2 of 4 episodes -> std sqrt((0 + var(b)) / 2), pooled
    within tasks (not the spread of the task means); the state row (4 of 4, 3 of 4) has a smaller std: the floor's is
    used. DMControl: a dead floor (0 everywhere) beside a state row with variance -> the state row's std, not the
    fewest episodes. Kitchen: no row with variance -> the cap."""
    cfg = smoke(tmp_path, "sizing.max_episodes=7", "sizing.min_episodes=1", "sizing.target_half_width=10.0")
    pilots = {"metaworld": {"random-init": {"a": [0, 0, 0, 0], "b": [1, 0, 1, 0]}, "state": {"a": [1, 1, 1, 1], "b": [1, 1, 1, 0]}},
              "dmcontrol": {"random-init": {"a": [0, 0, 0, 0]}, "state": {"a": [1, 0, 0, 0]}},
              "kitchen": {"random-init": {"a": [0, 0, 0, 0]}, "state": {"a": [1, 1, 1, 1]}}}
    paths = {}
    for run in cfg.suites:
        paths[run.suite] = []
        for name, outcomes in pilots[run.suite].items():
            path = tmp_path / run.suite / name / "results.jsonl"
            for task, successes in outcomes.items():
                write_record(path, BCRecord(
                    run_id=f"{name}-{task}", encoder={"hash": name, "name": name}, suite=run.suite, task=task, seed=100,
                    epoch=1, final=True, value=100.0 * float(np.mean(successes)),
                    episode_results=[Episode(100 + i, bool(x), bool(x), 0.0, 100.0 * x) for i, x in enumerate(successes)]))
            paths[run.suite].append(path)
    sized = size_episodes(cfg, paths)
    floor = math.sqrt((0.0 + np.var([100, 0, 100, 0], ddof=1)) / 2)
    mw = sized["metaworld"]
    assert mw["rows"]["random-init"]["std"] == pytest.approx(floor) and mw["rows"]["random-init"]["tasks"] == 2
    assert mw["rows"]["state"]["std"] < floor and mw["std"] == pytest.approx(floor) and "random-init" in mw["rule"]
    assert mw["needed"] == episodes_for(floor, 1, 1, 10.0) and mw["episodes"] == 7
    dmc = sized["dmcontrol"]
    assert dmc["rows"]["random-init"]["std"] == 0.0 and dmc["std"] == pytest.approx(np.std([100, 0, 0, 0], ddof=1))
    assert "state" in dmc["rule"] and dmc["needed"] == episodes_for(dmc["std"], 1, 1, 10.0)
    assert sized["kitchen"]["std"] == 0.0 and sized["kitchen"]["episodes"] == 7 and "cap" in sized["kitchen"]["rule"]


def test_corpus_rules_reject_evaluation_tasks_and_seeds(tmp_path):
    cfg = smoke(tmp_path)
    check_corpus(cfg)  # the smoke config itself is valid
    bad_task = dataclasses.replace(cfg, corpus=[CorpusPart("metaworld", ["drawer-close:expert"], 1, 4, 10_000)])
    with pytest.raises(ConfigError, match="drawer-close"):  # shares the drawer with drawer-open
        check_corpus(bad_task)
    bad_domain_task = dataclasses.replace(cfg, corpus=[CorpusPart("dmcontrol", ["walker-walk:random"], 1, 4, 20_000)])
    with pytest.raises(ConfigError, match="walker-walk"):
        check_corpus(bad_domain_task)
    bad_seed = dataclasses.replace(cfg, corpus=[CorpusPart("kitchen", ["top-burner:random"], 1, 4, 120)])
    with pytest.raises(ConfigError, match="evaluation seeds"):
        check_corpus(bad_seed)
    unknown = dataclasses.replace(cfg, corpus=[CorpusPart("dmcontrol", ["hopper-flip:random"], 1, 4, 20_000)])
    with pytest.raises(ConfigError, match=r"unknown task:motion \['hopper-flip:random'\]"):  # before any stage runs
        check_corpus(unknown)
    for name in ("benchmark/cpu", "benchmark/cpu_reduced"):  # the committed configs pass, every corpus task included
        check_corpus(load_config(BenchmarkConfig, name))


def test_same_images_per_step_for_both_objectives(tmp_path):
    cfg = load_config(BenchmarkConfig, "benchmark/cpu")
    assert same_images(cfg, "mae") == 64 and same_images(cfg, "stp") == 32  # 64 frames either way
    with pytest.raises(ConfigError, match="images_per_step"):
        same_images(dataclasses.replace(cfg, images_per_step=63), "stp")


def test_corpus_motions_are_seeded_strided_and_in_bounds():
    suite = get_suite("dmcontrol-corpus")
    assert "cartpole-swingup:random" in suite.available_tasks()
    assert "cartpole-swingup:expert" not in suite.available_tasks()  # no vectorised reward, no planner
    assert "reacher-easy:expert" in suite.available_tasks()
    with suite.make_env("cartpole-swingup:random", image_size=16) as env:
        assert (env.native_fps, env.every, env.fps) == (100, 4, 25)  # 10 ms control steps, 25 recorded frames/s
        motion = suite.make_expert(env)
        runs = []
        for _ in range(2):
            observation = env.reset(7)
            motion.reset(7)
            actions = []
            for _ in range(5):
                actions.append(motion.act(observation))
                observation, _, _, _ = env.step(actions[-1])
            runs.append((np.stack(actions), observation.state))
        np.testing.assert_array_equal(runs[0][0], runs[1][0])
        np.testing.assert_array_equal(runs[0][1], runs[1][1])
        assert np.all(runs[0][0] >= env.action_low) and np.all(runs[0][0] <= env.action_high)
        assert observation.images["0"].shape == (16, 16, 3)
    with pytest.raises(KeyError, match="TASK:MOTION"):
        split_task("cartpole-swingup")


def test_random_motion_is_smooth():
    class Box:
        action_low, action_high = -np.ones(3, np.float32), np.ones(3, np.float32)

    motion = RandomMotion(Box())
    motion.reset(0)
    actions = np.stack([motion.act(None) for _ in range(2000)])
    steps = np.abs(np.diff(actions, axis=0)).mean()
    assert steps < 0.5 * np.abs(actions - actions.mean(0)).mean()  # drifts, not white noise
    assert 0.3 < actions.std() < 0.8


@pytest.mark.slow
def test_benchmark_smoke_end_to_end(tmp_path):
    cfg = smoke(tmp_path)
    page = run_benchmark(cfg)
    out = tmp_path / "bench"
    stages = [r["stage"] for r in read_jsonl(out / STAGE_LOG)]
    suites = ("metaworld", "dmcontrol", "kitchen")
    encoders = ("random-init", "mae", "stp", "mae-post", "stp-post", "maskvit-trunk")
    controls = ("state-supervised", "state", "blind")
    expected = (
        [f"corpus-{p.suite}-{t}" for p in cfg.corpus for t in p.tasks]
        + ["corpus-composition"] + [f"demos-{s}" for s in suites] + [f"proxy-demos-{s}" for s in suites]
        + ["sizing", "pretrain-mae", "pretrain-stp"] + [f"proxy-curves-{s}" for s in suites]
        + [f"post-pretrain-{s}-{o}" for s in suites for o in ("mae", "stp")] + [f"positive-control-{s}" for s in suites]
        + ["maskvit-trunk"] + [f"proxies-{s}" for s in suites]
        + [f"bc-{s}-{e}" for s in suites for e in encoders + controls] + ["report"] + [f"attention-{s}" for s in suites]
        + ["results-page"]
    )
    assert stages == expected
    records = read_jsonl(out / STAGE_LOG)
    assert all(r["seconds"] > 0 and r["finished"] for r in records)
    assert all(r["commands"][0].startswith("stp bc ") for r in records if r["stage"].startswith("bc-"))

    composition = json.loads((out / "corpus" / "composition.json").read_text())
    assert [p["suite"] for p in composition["parts"]] == list(suites)
    assert {t["fps"] for p in composition["parts"] for t in p["tasks"].values()} == {40, 25, 12}
    sizing = json.loads((out / "sizing.json").read_text())
    assert set(sizing) == set(suites) and all(set(s["rows"]) == {"random-init", "state"} for s in sizing.values())
    assert all(r["episodes"] == 2 for s in sizing.values() for r in s["rows"].values())

    report = (out / "report" / "report.md").read_text()
    for control in controls:  # the control rows are labelled as controls in the report
        assert re.search(rf"\| {control} \(control\)( \[[0-9a-f]{{8}}\])? \|", report), control
    for encoder in encoders:  # a row per encoder (labelled `name [hash8]` where checkpoints share a name)
        assert re.search(rf"\| {re.escape(encoder)}( \[[0-9a-f]{{8}}\])? \|", report), encoder
    for suite, task in (("metaworld", "drawer-open"), ("dmcontrol", "reacher-hard"), ("kitchen", "microwave")):
        assert task in report and suite in report
    text = page.read_text()
    for stage in expected[:-1]:  # the page is written by the last stage, before it is logged
        assert f"| {stage} |" in text
    assert "## How to run" in text and "make benchmark-cpu" in text
    for suite in suites:
        assert (out / "attention" / suite / "attention.png").is_file()
    # The STP and MAE runs saw the same number of images.
    assert "| pretrain/mae | mae_vit_tiny_patch8 | 2 | 8 |" in text and "| pretrain/stp | stp_vit_tiny_patch8 | 2 | 8 |" in text
    assert "previews/step_00000002.png" in text
    # The verdict: every pre-trained encoder against the floor and STP - MAE, per suite.
    assert "## Verdict" in text and "Target (a pre-trained encoder's interval" in text
    for suite in suites:
        assert re.search(rf"\| {suite} \| stp \| mae \| ", text) and re.search(rf"\| {suite} \| mae-post \| random-init \| ", text)
    # The proxies: every encoder and control, the MAE / STP checkpoints as curves (steps 1 and 2), and the plot.
    for suite in suites:
        rows = json.loads((out / "proxies" / f"curves_{suite}.json").read_text()) + json.loads((out / "proxies" / f"{suite}.json").read_text())
        names = {r["encoder"] for r in rows}
        assert {"random-init", "mae@1", "mae@2", "stp@1", "stp@2", "pixels (control)", *controls, "mae-post", "stp-post"} <= names, names
        assert all(r["episodes"] == 2 and np.isfinite(r["probe_r2"]) and r["heldout_action_error"] >= 0 for r in rows)
        assert re.search(rf"\| state-supervised \| -?[0-9.]+ \| [0-9.]+ \| [0-9.]+ \|", text)
    assert "Spearman with success" in text and (out / "proxies" / "curves.png").is_file()
    assert re.search(rf"\| metaworld \| state-supervised \| random-init \| ", text) and re.search(r"\| kitchen \| state \| blind \| ", text)
    # MaskViT's 64 px trunk does not pair with the 32 px encoders here: each suite's row names its own tasks only
    unpaired = re.search(r"\| metaworld \| maskvit-trunk \| random-init \| not paired: (.*?) \|", text)
    assert unpaired and "metaworld/drawer-open" in unpaired[1] and "kitchen/" not in unpaired[1], unpaired
    # Every linked file is published next to the page, so its links work wherever the page is committed.
    links = re.findall(r"\]\(([^)]+)\)", text)
    assert links and all((page.parent / link).is_file() for link in links), [l for l in links if not (page.parent / l).is_file()]
    assert all(str(page.with_suffix("")) in str((page.parent / link).resolve()) for link in links if link.endswith(".png"))

    # Resumable: a rerun skips every recorded stage and records nothing new.
    run_benchmark(cfg)
    assert [r["stage"] for r in read_jsonl(out / STAGE_LOG)] == expected
    # Changed inputs: the stages that rewrite their outputs run again; one whose outputs would mix stops the run.
    run_benchmark(dataclasses.replace(cfg, bootstrap_reps=cfg.bootstrap_reps + 100))
    assert [r["stage"] for r in read_jsonl(out / STAGE_LOG)] == expected + ["report", "results-page"]
    moved = dataclasses.replace(cfg, suites=[dataclasses.replace(cfg.suites[0], tasks=["assembly"]), *cfg.suites[1:]])
    with pytest.raises(DataError, match="stage demos-metaworld was run with other inputs"):
        run_benchmark(moved)


def test_stages_rerun_or_stop_when_their_inputs_change(tmp_path):
    """A recorded stage is skipped with the same inputs, run again when it rewrites its outputs, and stops the
    benchmark with a one-line error when its outputs (appended results, resumed training) would mix two configs."""
    from eval.benchmark.runner import Runner

    runner, ran = Runner(smoke(tmp_path)), []
    runner.stage("bc-x", lambda: ran.append("bc"), {"tasks": ["drawer-open"]})
    runner.stage("bc-x", lambda: ran.append("again"), {"tasks": ["drawer-open"]})
    runner.stage("report", lambda: ran.append("report"), [1], rewrites=True)
    runner.stage("report", lambda: ran.append("report 2"), [2], rewrites=True)
    assert ran == ["bc", "report", "report 2"]
    with pytest.raises(DataError, match=r"stage bc-x was run with other inputs .* give another out= or remove") as error:
        runner.stage("bc-x", lambda: ran.append("mixed"), {"tasks": ["assembly"]})
    assert "\n" not in str(error.value) and ran[-1] == "report 2"
    records = read_jsonl(tmp_path / "bench" / STAGE_LOG)
    assert [r["stage"] for r in records] == ["bc-x", "report", "report"] and len({r["inputs"] for r in records}) == 3
    legacy = {k: v for k, v in records[0].items() if k != "inputs"}  # a record written before inputs were kept
    (tmp_path / "bench" / STAGE_LOG).write_text(json.dumps(legacy) + "\n")
    runner.stage("bc-x", lambda: ran.append("legacy"), {"tasks": ["assembly"]})
    assert ran[-1] == "report 2"


def test_verdict_intervals_are_the_report_tables(tmp_path):
    """The page's verdict and `stp report`'s paired table bootstrap the same resamples (all suites together);
    `--rereport` redoes a written page's report sections from the records next to it, keeping the rest."""
    from eval.benchmark import verdict_lines
    from eval.benchmark.page import rereport
    from eval.report import write_report

    rng = np.random.default_rng(3)
    page = tmp_path / "results.md"
    for suite, tasks in (("metaworld", ("button-press-topdown", "hammer")), ("kitchen", ("microwave",))):
        for task in tasks:
            for seed in (100, 200, 300):
                for name, p in (("random-init", 0.4), ("stp", 0.6)):
                    # continuous values (a score), so that intervals from other resamples would differ
                    episodes = [Episode(seed * 10 + i, 0.0, 0.0, 0.0, float(v)) for i, v in enumerate(rng.uniform(0, 100 * p, 10))]
                    record = BCRecord(run_id=f"{name}-{suite}-{task}-{seed}", encoder={"name": name, "hash": name * 2},
                                      suite=suite, task=task, seed=seed, epoch=100, final=True, profile="cpu",
                                      value=float(np.mean([e.value for e in episodes])), protocol={"suite": suite},
                                      demos={"root": f"/demos/{task}", "episodes": 25, "frames": 5000},
                                      episode_seeds=[seed * 10, seed * 10 + 9], episode_results=episodes)
                    write_record(tmp_path / "results" / "bc" / suite / name / "results.jsonl", record)
    paths = sorted(tmp_path.glob("results/bc/*/*/results.jsonl"))
    cfg = load_config(BenchmarkConfig, "benchmark/smoke", [f"out={tmp_path / 'bench'}"])
    verdict = "\n".join(verdict_lines(cfg, paths))
    report = write_report(paths, baseline="random-init", reps=cfg.bootstrap_reps)
    table = report.split("### Paired difference to `random-init`, last")[1]
    stp_row = next(line for line in table.splitlines() if line.startswith("| stp |")).split(" | ")
    for suite, column in (("metaworld", 1), ("kitchen", 3)):
        diff = stp_row[column].split(" (")[0]
        assert re.search(rf"\| {suite} \| stp \| random-init \| {re.escape(diff)} \|", verdict), (suite, diff, verdict)

    stale = tmp_path / "results" / "report_stp-post_vs_mae-post" / "metaworld"
    stale.mkdir(parents=True)
    page.write_text("# head\n\nkept\n\n## Verdict (old)\n\nold numbers\n\n## Time estimate per stage\n\nkept too\n")
    rereport(cfg, page, "the test's command")
    text = page.read_text()
    assert text.startswith("# head\n\nkept\n\n## Verdict") and text.endswith("## Time estimate per stage\n\nkept too\n")
    assert "old numbers" not in text and "the test's command" in text and verdict.split("\n", 1)[1] in text
    assert "## Results (`stp report`, baseline random-init)" in text and (tmp_path / "results" / "report" / "last.png").is_file()
    assert not stale.exists()
    assert "this run evaluates" not in verdict  # the smoke config runs all three suites
    two = load_config(BenchmarkConfig, "benchmark/smoke", [f"out={tmp_path / 'bench2'}"])
    two.suites = [r for r in two.suites if r.suite != "dmcontrol"]
    assert "three suites; this run evaluates 2 of them (metaworld, kitchen)" in "\n".join(verdict_lines(two, paths))


def test_verdict_says_why_a_suite_does_not_decide(tmp_path):
    """A suite where no pre-trained encoder decides gets its reason from the controls and proxies: on metaworld the
    positive control wins (pre-training does not reach it; the proxy trend says when it would), on the kitchen it
    does not decide either (the episodes that would resolve its gain, from sizing's floor std)."""
    from eval.benchmark import verdict_lines
    from eval.benchmark.sizing import episodes_for

    out = tmp_path / "bench"
    successes = {"metaworld": {"random-init": 3, "mae": 3, "stp": 3, "state-supervised": 9, "state": 10, "blind": 0},
                 "kitchen": {"random-init": 3, "mae": 3, "stp": 2, "state-supervised": 4, "state": 9, "blind": 0}}
    for suite, rows in successes.items():
        for name, k in rows.items():
            for seed in (100, 200, 300):
                episodes = [Episode(seed + i, 0.0, 0.0, 0.0, 100.0 * (i < k)) for i in range(10)]
                encoder = {"name": name, "hash": name} | ({"control": name} if name in ("state", "blind") else {})
                record = BCRecord(run_id=f"{name}-{suite}-{seed}", encoder=encoder, suite=suite, task="t", seed=seed,
                                  epoch=100, final=True, profile="cpu", value=10.0 * k, protocol={"suite": suite},
                                  demos={"root": "/demos/t", "episodes": 25, "frames": 5000},
                                  episode_seeds=[seed, seed + 9], episode_results=episodes)
                write_record(out / "bc" / suite / name / "results.jsonl", record)

    def row(name, r2):
        return {"task": "t", "encoder": name, "probe_r2": r2, "heldout_action_error": 0.5}
    (out / "proxies").mkdir()
    (out / "proxies" / "curves_metaworld.json").write_text(json.dumps(
        [row("random-init", 0.5), row("mae@100", 0.52), row("mae@200", 0.54), row("mae@400", 0.56)]))
    (out / "proxies" / "metaworld.json").write_text(json.dumps([row("state-supervised", 0.6)]))
    (out / "sizing.json").write_text(json.dumps({"kitchen": {"std": 45.8, "tasks": 1, "seeds": 3, "episodes": 10}}))
    cfg = smoke(tmp_path)
    cfg.suites = [r for r in cfg.suites if r.suite != "dmcontrol"]
    text = "\n".join(verdict_lines(cfg, sorted(out.glob("bc/*/*/results.jsonl")), out))
    metaworld = next(line for line in text.splitlines() if line.startswith("- **metaworld**"))
    kitchen = next(line for line in text.splitlines() if line.startswith("- **kitchen**"))
    assert "random-init reaches 30.0 against the state control's 100.0 (70.0 points)" in metaworld
    assert "The positive control beats random-init (+60.0 [" in metaworld and "pre-training at this budget does not reach it" in metaworld
    assert "this run pre-trains 400 steps): mae 1,600 steps (extrapolated)" in metaworld
    assert "The positive control does not decide either (+10.0 [" in kitchen
    assert f"would take {episodes_for(45.8, 1, 3, 10.0)} episodes per evaluation (1 x 3 tasks x seeds; this run: 10)" in kitchen
    assert "Proxy curves" not in kitchen, text


def test_proxy_budget_extrapolates_the_log_linear_trend():
    """The page's budget line: R^2 gains +0.02 per doubling from +0.06 at step 400 reach the positive control's
    +0.10 at 400 x 2^2 = 1600 steps; a curve already past it says where."""
    from eval.benchmark.proxies import budget_lines

    def row(name, r2):
        return {"task": "t", "encoder": name, "probe_r2": r2, "heldout_action_error": 0.5}

    rows = [row("random-init", 0.5), row("state-supervised", 0.6), row("mae@100", 0.52), row("mae@200", 0.54),
            row("mae@400", 0.56), row("stp@100", 0.61), row("stp@200", 0.62)]
    lines = budget_lines({"metaworld": rows})
    assert "| metaworld | mae | +0.060 | +0.0200 | +0.100 | 1,600 |" in lines, lines
    assert "| metaworld | stp | +0.120 | +0.0100 | +0.100 | reached by step 100 |" in lines, lines
