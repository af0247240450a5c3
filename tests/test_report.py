"""`stp report` against tables, intervals and paired differences computed by hand."""

import hashlib
import json

import numpy as np
import pytest
from scipy import stats

from eval.report import build_table, collect_runs, comparisons, estimate, read_records, write_report
from stp.cli import main

PROTOCOL = {"episodes": 5, "horizon": 200, "image_size": 112, "history_window": 3}


def record(encoder, task, seed, epoch, value, final=False, suite="metaworld", mode="frozen", digest=None, outcomes=None,
           protocol=None, demos=None, episode_base=None, **encoder_extra):
    """A results line as `stp bc` writes it; `outcomes` (success 0/1 per episode) gives `episode_results`."""
    digest = digest or hashlib.sha256(encoder.encode()).hexdigest()[:16]
    protocol = dict(protocol or PROTOCOL)
    demos = demos or {"root": f"/demos/{task}", "episodes": 10, "frames": 1000}
    rid = hashlib.sha256(json.dumps([digest, suite, task, seed, mode, protocol, demos]).encode()).hexdigest()[:16]
    r = {"run_id": rid, "encoder": {"name": encoder, "path": None, "hash": digest, **encoder_extra},
         "mode": mode, "suite": suite, "task": task, "seed": seed, "epoch": epoch, "final": final,
         "metric": "success", "value": value, "profile": "cpu", "protocol": protocol, "demos": demos}
    if outcomes is not None:
        base = seed if episode_base is None else episode_base
        r["episode_results"] = [[base + i, bool(o), bool(o), 0.0] for i, o in enumerate(outcomes)]
        r["episode_seeds"] = [base, base + len(outcomes) - 1]
        r["value"] = 100.0 * float(np.mean(outcomes))
    return r


def write(path, records):
    path.write_text("".join(json.dumps(r) + "\n" for r in records))
    return path


def test_report_reproduces_hand_computed_table(tmp_path):
    # encoder A, metaworld: task t1 seeds 100 (evals 40 -> 80 -> 60) and 200 (100 -> 100 -> 100)
    #   best: t1 = (80 + 100) / 2 = 90, last: t1 = (60 + 100) / 2 = 80
    #   task t2: both seeds 20 (one evaluation) -> best = last = 20 with a zero-width interval
    #   suite average best = (90 + 20) / 2 = 55, last = (80 + 20) / 2 = 50
    # encoder A, dmcontrol: one task, seeds 50 and 70 -> 60; WA best = (90 + 20 + 60) / 3 = 56.67
    # No episode outcomes in these records: the bootstrap resamples seed means.
    a = [record("A", "t1", 100, e, v) for e, v in [(5, 40.0), (10, 80.0)]] + [record("A", "t1", 100, 15, 60.0, final=True)]
    a += [record("A", "t1", 200, e, 100.0, final=(e == 15)) for e in (5, 10, 15)]
    a += [record("A", "t2", s, 15, 20.0, final=True) for s in (100, 200)]
    a += [record("A", "walker-walk", 100, 15, 50.0, True, "dmcontrol"), record("A", "walker-walk", 200, 15, 70.0, True, "dmcontrol")]
    # encoder B in a second file, plus an incomplete run that must not count, and a duplicate (rerun) line.
    b = [record("B", "t1", 100, 15, 10.0, final=True), record("B", "t1", 100, 15, 30.0, final=True)]
    b += [record("B", "t2", 100, 5, 99.0)]
    first, second = write(tmp_path / "a.jsonl", a), write(tmp_path / "b.jsonl", b)

    text = write_report([first, second], tmp_path / "report", reps=2000)
    md = (tmp_path / "report" / "report.md").read_text()
    assert md == text
    # Summary (best): A metaworld 55.0, dmcontrol 60.0, WA 56.7; B metaworld only t1 (30.0, rerun wins).
    # Two seeds a < b give the interval [a, b]; the suite mean (t1 + t2) / 2 resamples to {50, 55, 60}.
    assert "| encoder | metaworld | dmcontrol | WA |" in md
    assert "| A | 55.0 [50.0, 60.0] | 60.0 [50.0, 70.0] | 56.7 [50.0, 63.3] |" in md
    assert "| B | 30.0 [30.0, 30.0] (1/2 tasks) | - | 30.0 [30.0, 30.0] (1/3 tasks) |" in md
    # Last evaluation: metaworld (80 + 20) / 2 = 50, WA (80 + 20 + 60) / 3 = 53.3.
    assert "| A | 50.0 [40.0, 60.0] | 60.0 [50.0, 70.0] | 53.3 [43.3, 63.3] |" in md
    # Per-task rows, best then last (2 seeds x 1 unit: the seed means).
    assert "| A | 90.0 [80.0, 100.0] | 20.0 [20.0, 20.0] | 55.0 [50.0, 60.0] | 2x1 |" in md
    assert "| A | 80.0 [60.0, 100.0] | 20.0 [20.0, 20.0] | 50.0 [40.0, 60.0] | 2x1 |" in md
    # IQM over A's 6 run scores (best): trim 1 of each end of [20, 20, 50, 70, 80, 100] -> (20+50+70+80)/4 = 55.
    assert "| A | 55.0 [" in md.split("IQM of run scores")[1]
    assert "Incomplete runs not counted: 1 (" + record("B", "t2", 100, 5, 0.0)["run_id"] + ")" in md
    assert "optimistically biased" in md
    for name in ("best.png", "last.png", "profile.png"):
        png = (tmp_path / "report" / name).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000


def test_two_checkpoints_with_one_name_are_two_rows(tmp_path):
    # Fails on the old code (keyed by display name): one row, and checkpoint 2's seed-100 run replaced checkpoint 1's.
    name = "stp_vit_tiny_patch16@400"
    records = [record(name, "t", 100, 100, 20.0, True, digest="aaaaaaaa11111111"),
               record(name, "t", 100, 100, 80.0, True, digest="bbbbbbbb22222222"),
               record(name, "t", 200, 100, 40.0, True, digest="aaaaaaaa11111111")]
    # A rerun of checkpoint 1's seed-200 run (same run_id and epoch, later line) still supersedes it.
    records.append(dict(records[-1], value=60.0))
    md = write_report([write(tmp_path / "r.jsonl", records)], reps=1000)
    assert f"| {name} [aaaaaaaa] | 40.0 [20.0, 60.0] |" in md  # (20 + 60) / 2
    assert f"| {name} [bbbbbbbb] | 80.0 [80.0, 80.0] |" in md
    with pytest.raises(ValueError, match=r"--baseline 'stp_vit_tiny_patch16@400' matches several encoders; use one of: "
                                         r"'stp_vit_tiny_patch16@400 \[aaaaaaaa\]', 'stp_vit_tiny_patch16@400 \[bbbbbbbb\]'"):
        write_report([tmp_path / "r.jsonl"], baseline=name)
    assert "Paired difference to `stp_vit_tiny_patch16@400 [aaaaaaaa]`" in write_report(
        [tmp_path / "r.jsonl"], baseline="aaaaaaaa", reps=200)


def test_a_family_with_one_checkpoint_per_suite_is_one_row(tmp_path):
    # mae-post: post-pre-trained once per suite (Table 1's layout), so one row, its checkpoints listed per suite.
    records = []
    for suite, digest in (("metaworld", "aaaaaaaa11111111"), ("kitchen", "bbbbbbbb22222222")):
        for seed, value in ((100, 20.0), (200, 40.0)):
            records.append(record("mae-post", "t", seed, 100, value, True, suite=suite, digest=digest))
            records.append(record("random-init", "t", seed, 100, 10.0, True, suite=suite))
    md = write_report([write(tmp_path / "r.jsonl", records)], reps=200)
    assert "| mae-post | 30.0 [20.0, 40.0] | 30.0 [20.0, 40.0] |" in md and "| mae-post [" not in md
    listed = next(line for line in md.splitlines() if line.startswith("- mae-post: one checkpoint per suite"))
    assert "metaworld [aaaaaaaa]" in listed and "kitchen [bbbbbbbb]" in listed
    # The family is found by its name or by a member checkpoint's hash prefix; "family:" is not a hash.
    for baseline in ("mae-post", "bbbbbbbb"):
        assert "Paired difference to `mae-post`" in write_report([tmp_path / "r.jsonl"], baseline=baseline, reps=200)
    with pytest.raises(ValueError, match="--baseline 'family' matches no encoder"):
        write_report([tmp_path / "r.jsonl"], baseline="family")


@pytest.mark.parametrize("score, horizon, pooled", [("return/10", 250, False), ("return/10", 1000, True), ("expert", 250, True)])
def test_weighted_average_pools_only_suites_on_a_0_100_scale(tmp_path, score, horizon, pooled):
    # metaworld 40 % success; dmcontrol 20 points: return / 10 over 250 steps is a 0-25 scale, not averaged in.
    dmc = {**PROTOCOL, "suite": "dmcontrol", "metric": "score", "score": score, "horizon": horizon}
    records = [record("A", "t", seed, 100, 40.0, True) for seed in (100, 200)]
    records += [dict(record("A", "r", seed, 100, 20.0, True, suite="dmcontrol", protocol=dmc), metric="score")
                for seed in (100, 200)]
    md = write_report([write(tmp_path / "r.jsonl", records)], out=tmp_path / "out", reps=200)
    summary = next(line for line in md.splitlines() if line.startswith("| A |"))
    wa = summary.split(" | ")[-1].rstrip(" |")
    assert wa.startswith("30.0 [30.0, 30.0]" if pooled else "40.0 [40.0, 40.0]"), summary
    assert ("it leaves out dmcontrol (score: return / 10, 250-step episodes)" in md) is not pooled
    assert (tmp_path / "out" / "profile.png").is_file()


def test_other_protocols_and_demo_sets_are_never_pooled(tmp_path):
    # Fails on the old code: a 2-episode run and a 5-episode run of one encoder were averaged into one cell.
    five = record("A", "t", 100, 100, 40.0, True)
    two = record("A", "t", 200, 100, 100.0, True, protocol=dict(PROTOCOL, episodes=2, horizon=20))
    runs, _ = collect_runs([five, two])
    found = comparisons(runs)
    assert len(found) == 2 and [list(c.cells.values())[0].keys() for c in found] == [{200}, {100}]
    assert "protocol differs from the other metaworld results: episodes 2 vs 5, horizon 20 vs 200" in found[0].title
    with pytest.raises(ValueError, match="the runs hold 2 comparisons, not one table"):
        build_table(runs, "best")
    md = write_report([write(tmp_path / "p.jsonl", [five, two])], reps=200)
    # summary and task rows, best and last
    assert md.count("| A | 40.0 [40.0, 40.0] |") == 4 and md.count("| A | 100.0 [100.0, 100.0] |") == 4
    assert "## Comparison 1 of 2" in md and "## Comparison 2 of 2" in md
    # Two demo sets of one task under one protocol: refused, naming both.
    other_demos = record("B", "t", 100, 100, 60.0, True, demos={"root": "/elsewhere/t", "episodes": 10, "frames": 1000, "hash": "d2"})
    with pytest.raises(ValueError, match=r"metaworld task 't' \(profile cpu\) has runs on 2 demo sets: .*/demos/t.*d2"):
        comparisons(collect_runs([five, other_demos])[0])


def test_each_task_is_scored_against_its_own_expert_return(tmp_path):
    """Tasks run with their own `--set expert_returns.TASK=...` are one comparison; one task's runs under two
    expert returns for it are not paired."""
    def scored(encoder, task, returns, outcomes):
        return record(encoder, task, 100, 100, 0.0, True, outcomes=outcomes,
                      protocol=dict(PROTOCOL, score="expert", expert_returns=returns))
    runs, _ = collect_runs([scored("A", "t1", {"t1": 200.0}, [1, 0]), scored("A", "t2", {"t2": 50.0}, [1, 1]),
                            scored("B", "t1", {"t1": 200.0}, [0, 0]), scored("B", "t2", {"t2": 50.0, "t1": 9.0}, [0, 1])])
    found = comparisons(runs)
    assert len(found) == 1 and sorted(found[0].suites["metaworld"]) == ["t1", "t2"]
    other = collect_runs([scored("A", "t1", {"t1": 200.0}, [1, 0]), scored("B", "t1", {"t1": 150.0}, [0, 0])])[0]
    from eval.report.tables import pairing_failures
    a, b = sorted(other, key=lambda r: r.name)
    assert pairing_failures(a, b, "last") == ["metaworld/t1 seed 100: protocol differs (expert_returns {'t1': 200.0} vs {'t1': 150.0})"]


def test_a_report_rewritten_in_its_folder_leaves_no_stale_plots(tmp_path):
    five = record("A", "t", 100, 100, 40.0, True)
    two = record("A", "t", 200, 100, 100.0, True, protocol=dict(PROTOCOL, episodes=2, horizon=20))
    out = tmp_path / "report"
    write_report([write(tmp_path / "two.jsonl", [five, two])], out=out, reps=50)
    assert {"c1-best.png", "c2-last.png", "c2-profile.png"} <= {p.name for p in out.iterdir()}
    (out / "notes.png").write_bytes(b"not the report's")  # a file the report did not write stays
    write_report([write(tmp_path / "one.jsonl", [five])], out=out, reps=50)
    assert sorted(p.name for p in out.iterdir()) == ["best.png", "last.png", "notes.png", "profile.png", "report.md"]


def test_intervals_resample_episodes_not_only_seed_means():
    # Three seeds with 4 of 10 successes each: the seed means are all 40, so resampling seeds alone gives the
    # zero-width interval [40, 40]; resampling the 30 episodes gives 100 K / 30 with K ~ Binomial(30, 0.4).
    outcomes = [[1, 1, 1, 1, 0, 0, 0, 0, 0, 0]] * 3
    runs, _ = collect_runs([record("A", "t", s, 100, 0, True, outcomes=o) for s, o in zip((100, 200, 300), outcomes)])
    cell = build_table(runs, "last").task_cells[("A", "metaworld", "t")]
    assert (cell.mean, cell.seeds, cell.units) == (40.0, 3, 30)
    low, high = (100 * stats.binom.ppf(q, 30, 0.4) / 30 for q in (0.025, 0.975))
    assert abs(cell.low - low) <= 100 / 30 + 1e-9 and abs(cell.high - high) <= 100 / 30 + 1e-9, (cell, low, high)
    # The same numbers by hand for one column: [0, 0, 0, 0, 100] -> 20 X, X ~ Binomial(5, 0.2): P(X = 0) = 0.33,
    # P(X <= 2) = 0.942 < 97.5% <= P(X <= 3) = 0.993, so the interval is [0, 60].
    assert estimate([np.array([0.0, 0, 0, 0, 100])], lambda columns: columns[0].mean()) == (20.0, 0.0, 60.0)


def paired_records(base_outcomes, other_outcomes, **other):
    """Baseline B and encoder X on one task, 3 BC seeds x 10 episodes, the same episode seeds unless told."""
    records = []
    for s, (b, x) in zip((100, 200, 300), zip(base_outcomes, other_outcomes)):
        records.append(record("B", "t", s, 100, 0, True, outcomes=b))
        records.append(record("X", "t", s, 100, 0, True, outcomes=x, **other))
    return records


def summary_row(md, label, selection="last", baseline="B"):
    section = md.split(f"### Paired difference to `{baseline}`, {selection}")[1]
    return next(line for line in section.splitlines() if line.startswith(f"| {label} |"))


def test_paired_difference_known_value_excludes_zero(tmp_path):
    base = [[1, 0, 0, 1, 0, 1, 1, 0, 0, 0], [0, 0, 1, 1, 1, 1, 0, 1, 0, 0], [1, 1, 1, 0, 1, 0, 0, 0, 0, 1]]
    # X wins 2 more episodes per seed (episodes where B failed), loses none: difference 100 * 6 / 30 = +20.
    other = []
    for b in base:
        x, flipped = list(b), 0
        for i, v in enumerate(b):
            if v == 0 and flipped < 2:
                x[i], flipped = 1, flipped + 1
        other.append(x)
    md = write_report([write(tmp_path / "r.jsonl", paired_records(base, other))], baseline="B", reps=2000)
    cells = summary_row(md, "X").split(" | ")
    diff, low, high = (float(v) for v in cells[1].replace("[", "").replace("]", "").replace(",", "").split())
    assert diff == 20.0 and 0 < low <= 20.0 <= high
    # 30 pairs, 6 of them +100: a resample has no win with probability (24/30)^30 = 0.1%, so the low end is above 0.
    # P(improvement), rliable's: per task Mann-Whitney over the 3 x 3 run-score pairs; X's score is B's + 20 per seed.
    xs = [100 * np.mean(x) for x in other]
    bs = [100 * np.mean(b) for b in base]
    by_hand = np.mean([(xi > bi) + 0.5 * (xi == bi) for xi in xs for bi in bs])
    assert cells[2].startswith(f"{by_hand:.2f} [")
    assert "| X | +20.0 [" in md.split("paired difference to `B` per task, last")[1]


def test_paired_difference_of_identical_encoders_includes_zero(tmp_path):
    rng = np.random.default_rng(1)
    base = [list(rng.integers(0, 2, 10)) for _ in range(3)]
    # Same outcomes under another encoder hash: difference 0 [0, 0], P(improvement) 0.5.
    md = write_report([write(tmp_path / "same.jsonl", paired_records(base, base))], baseline="B", reps=1000)
    assert summary_row(md, "X").startswith("| X | +0.0 [+0.0, +0.0] | 0.50 [")
    # Wins and losses that cancel (3 each): difference 0 with an interval on both sides of it.
    other = [list(b) for b in base]
    for s in range(3):
        ones, zeros = [i for i, v in enumerate(base[s]) if v], [i for i, v in enumerate(base[s]) if not v]
        other[s][ones[0]], other[s][zeros[0]] = 0, 1
    md = write_report([write(tmp_path / "noisy.jsonl", paired_records(base, other))], baseline="B", reps=1000)
    cells = summary_row(md, "X").split(" | ")
    diff, low, high = (float(v) for v in cells[1].replace("[", "").replace("]", "").replace(",", "").split())
    assert diff == 0.0 and low < 0 < high


def test_pairs_that_differ_are_refused_naming_the_condition(tmp_path):
    base = [[1, 0, 1, 0, 1, 0, 1, 0, 1, 0]] * 3
    # Other episode seeds (e.g. demos or evaluation collected from another base seed): refused.
    md = write_report([write(tmp_path / "seeds.jsonl", paired_records(base, base, episode_base=5000))], baseline="B", reps=200)
    assert summary_row(md, "X").startswith("| X | not paired | not paired |")
    assert "Not paired with `B`: X: metaworld/t seed 100: episode seeds differ (100..109, 10 vs 5000..5009, 10)" in md
    # Another encoder input (image size, token count): refused, and the protocol lines say so.
    records = [dict(r, encoder=dict(r["encoder"], image_size=112 if r["encoder"]["name"] == "B" else 64,
                                    num_tokens=49 if r["encoder"]["name"] == "B" else 16)) for r in paired_records(base, base)]
    md = write_report([write(tmp_path / "input.jsonl", records)], baseline="B", reps=200)
    assert "metaworld/t seed 100: encoder input differs (image_size 112 vs 64); metaworld/t seed 100: encoder input " \
           "differs (num_tokens 49 vs 16)" in md
    assert "- encoder input differs between encoders: B: image_size 112, num_tokens 49; X: image_size 64, num_tokens 16" in md
    # Another protocol: X is in another comparison, where the baseline has no runs.
    md = write_report([write(tmp_path / "proto.jsonl", paired_records(base, base, protocol=dict(PROTOCOL, horizon=20)))],
                      baseline="B", reps=200)
    assert "No paired differences here: the baseline `B` has no runs under this protocol and demo set." in md
    assert "(protocol differs from the other metaworld results: horizon 20 vs 200)" in md or \
           "(protocol differs from the other metaworld results: horizon 200 vs 20)" in md
    with pytest.raises(ValueError, match=r"--baseline 'nobody' matches no encoder; use one of: 'B', 'X'"):
        write_report([tmp_path / "proto.jsonl"], baseline="nobody")


def test_bad_lines_name_the_file_and_line(tmp_path):
    path = tmp_path / "r.jsonl"
    path.write_text(json.dumps(record("A", "t", 1, 1, 1.0)) + "\n{not json\n")
    with pytest.raises(ValueError, match=r"r.jsonl:2: not valid JSON"):
        read_records([path])
    path.write_text('{"run_id": "x"}\n')
    with pytest.raises(ValueError, match=r"r.jsonl:1: record lacks field"):
        read_records([path])
    path.write_text(json.dumps(dict(record("A", "t", 1, 1, 1.0), encoder={"name": "A"})) + "\n")
    with pytest.raises(ValueError, match=r"r.jsonl:1: record's encoder has no hash"):
        read_records([path])


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    """demos/drawer-open: two real expert episodes (64 px), shared with tests/test_bc.py and tests/test_features.py."""
    from test_features import shared_demos

    return shared_demos(tmp_path_factory)


@pytest.mark.slow
def test_paired_report_on_real_bc_records(demos, tmp_path, capsys):
    # Two encoders through the real `stp bc` (same demos, BC seeds, episode seeds), then `stp report --baseline`.
    common = ["--demos", str(demos), "--task", "drawer-open", "--seed", "100", "--seed", "200", "--set", "episodes=2",
              "--set", "horizon=20", "--set", "bc_epochs=2", "--set", "bc_eval_every=1", "--set", "image_size=64",
              "--set", "num_demos=2", "--workers", "0", "--no-progress", f"cache_dir={tmp_path / 'cache'}"]
    for arch in ("tiny", "small"):
        assert main(["bc", "--encoder", f"random:vit_{arch}_patch16", "--name", arch, "--out", str(tmp_path / arch), *common]) == 0
    capsys.readouterr()
    assert main(["report", str(tmp_path / "tiny"), str(tmp_path / "small"), "--baseline", "tiny", "--out", str(tmp_path / "report")]) == 0
    md = capsys.readouterr().out
    records = [json.loads(line) for arch in ("tiny", "small") for line in (tmp_path / arch / "results.jsonl").read_text().splitlines()]
    last = {(r["encoder"]["name"], r["seed"]): r for r in records if r["final"]}
    # The paired difference by hand: per (BC seed, episode seed), small's success minus tiny's, averaged.
    pairs = [(a, b) for s in (100, 200) for a, b in zip(last[("small", s)]["episode_results"], last[("tiny", s)]["episode_results"])]
    diffs = [100.0 * (a["success"] - b["success"]) for a, b in pairs]
    assert len(diffs) == 4 and all(a["seed"] == b["seed"] for a, b in pairs)
    assert summary_row(md, "small", baseline="tiny").startswith(f"| small | {np.mean(diffs):+.1f} [")
    assert "| small | " in md.split("### Summary, last evaluation")[1] and "| tiny | " in md
    assert "not paired" not in md
    for name in ("best.png", "last.png", "profile.png", "paired_best.png", "paired_last.png"):
        assert (tmp_path / "report" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_control_rows_are_labelled_controls_whatever_their_name(tmp_path):
    """A control row renamed by `stp bc --name` is still labelled a control, and --baseline finds it by either name."""
    rng = np.random.default_rng(2)
    base = [list(rng.integers(0, 2, 10)) for _ in range(3)]
    records = paired_records(base, base)
    for r in records:
        if r["encoder"]["name"] == "B":
            r["encoder"]["control"] = "blind"
    path = write(tmp_path / "c.jsonl", records)
    for baseline in ("B", "B (control)"):
        md = write_report([path], baseline=baseline, reps=200)
        assert "| B (control) |" in md and "Paired difference to `B (control)`" in md


def test_a_demo_recipe_in_some_records_does_not_split_a_comparison():
    """Records of 2026-12-18 carried the profile's demo recipe (demo_action_noise, demo_noise_free_labels) in their
    protocol, others did not; the recipe is no BC setting (the demos' hash names the demos), so the committed
    kitchen records at 200 DART demos are one comparison, and new records leave it out (eval.bc.protocol_record)."""
    from eval.bc import protocol_record
    from eval.suites import get_suite

    paths = ["docs/calibration/bc_kitchen-sites-200-dart_state.jsonl", "docs/calibration/bc_kitchen-sites-200-dart_blind.jsonl"]
    records = read_records(paths)
    assert any("demo_action_noise" in r.protocol for r in records) and any("demo_action_noise" not in r.protocol for r in records)
    runs, _ = collect_runs(records)
    assert len(comparisons(runs)) == 1
    assert not {"demo_action_noise", "demo_noise_free_labels"} & set(protocol_record(get_suite("kitchen").protocol("cpu")))
