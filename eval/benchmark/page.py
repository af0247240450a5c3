"""The results page (docs/results-cpu.md) from a run folder, and the page of a benchmark not yet run; its fixed text is page.md."""

from __future__ import annotations

import json
import os
import platform
import re
import shutil
import string
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from eval.benchmark.config import MASKVIT, POSITIVE, BenchmarkConfig
from eval.benchmark.costs import estimate_section
from eval.benchmark.proxies import budget_text, budgets, final_success, proxy_lines, read_proxies
from eval.benchmark.runner import STAGE_LOG
from eval.benchmark.sizing import episodes_for
from stp.errors import ConfigError
from stp.io import read_jsonl, write_text_atomic


TEMPLATE = Path(__file__).with_name("page.md")


def section(name: str, **values: Any) -> list[str]:
    """The lines of one section of page.md with its `$placeholders` filled, and a blank line after it."""
    parts = re.split(r"^<!-- section: ([a-z-]+) -->\n", TEMPLATE.read_text(), flags=re.M)
    sections = dict(zip(parts[1::2], parts[2::2]))
    return string.Template(sections[name].strip("\n")).substitute(values).split("\n") + [""]


def machine() -> str:
    import torch

    model = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                  if line.startswith("model name")), platform.processor()) if Path("/proc/cpuinfo").is_file() else platform.processor()
    return (f"{model}, {os.cpu_count()} CPU cores visible, {platform.system()} {platform.release()}, "
            f"Python {platform.python_version()}, torch {torch.__version__}")


def _pretrain_rows(out: Path, rel: Callable[[Path], str]) -> list[str]:
    """The pre-training table; `rel` publishes a run file next to the page and returns its link."""
    rows = ["| run | objective | steps | images seen | final loss | mean samples/s | precision | loss curve, last preview |",
            "|---|---|---|---|---|---|---|---|"]
    for metrics in sorted(out.glob("**/metrics.jsonl")):
        if MASKVIT in metrics.parts or "bc" in metrics.parts:
            continue
        records = [r for r in read_jsonl(metrics) if "loss" in r]
        config = (metrics.parent / "config.yaml")
        if not records or not config.is_file():
            continue
        from stp.config import load_config
        from stp.train_config import TrainConfig

        train = load_config(TrainConfig, config)
        samples_per_step = train.effective_batch_size or train.batch_size * train.accum_iter  # one process (the CPU benchmark)
        images = records[-1]["step"] * samples_per_step * train.data.num_frames
        speed = np.mean([r["samples_per_s"] for r in records if "samples_per_s" in r]) if records else float("nan")
        previews = sorted((metrics.parent / "previews").glob("*.png"))
        links = f"[metrics.jsonl]({rel(metrics)})" + (f", [{previews[-1].name}]({rel(previews[-1])})" if previews else "")
        rows.append(f"| {metrics.parent.relative_to(out)} | {train.model.name} | {records[-1]['step']} | {images} | "
                    f"{records[-1]['loss']:.4f} | {speed:.1f} | {records[-1].get('precision', '?')} (amp {train.amp}) | {links} |")
    return rows


def publisher(out: Path, page: Path) -> Callable[[Path], str]:
    """`rel(path)`: copy a file of the run folder into the page's asset folder (docs/results-cpu/, so the page's
    links work in git); its link from the page."""
    assets = page.with_suffix("")

    def rel(path: Path) -> str:
        path = Path(path)
        if path.is_file() and path.resolve().is_relative_to(out.resolve()):
            target = assets / path.resolve().relative_to(out.resolve())
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, target)
            path = target
        return os.path.relpath(path, page.parent)
    return rel


def write_page(cfg: BenchmarkConfig, page: Path, seconds: float) -> None:
    """docs/results-cpu.md from the run folder: how to run, machine, stages, corpus, sizing, the report."""
    out = Path(cfg.out)
    stages = read_jsonl(out / STAGE_LOG)
    rel = publisher(out, page)
    lines = [
        *section("head", command=cfg.command, out=cfg.out, date=time.strftime("%Y-%m-%d")),
        *section("how-to-run"),
        *section("what-it-runs"),
        *section("stages", out=cfg.out, stage_log=STAGE_LOG, machine=machine(), minutes=f"{seconds / 60:.1f}",
                 stage_minutes=f"{sum(s['seconds'] for s in stages) / 60:.1f}")[:-1],
    ]
    for s in stages:
        commands = "<br>".join(f"`{c}`" for c in s["commands"]) or "(python: eval/benchmark/)"
        lines.append(f"| {s['stage']} | {s['seconds']:.1f} | {s['finished']} | {commands} |")
    lines += corpus_lines(out, rel)
    lines += ["", "## Pre-training and post-pre-training", "",
              "Same budget = the same images seen and the same steps (STP: pairs, MAE: single frames); compute is "
              "the samples/s and the stage wall times.", "", *_pretrain_rows(out, rel)]
    lines += sizing_lines(out, rel)
    lines += report_lines(cfg, out, rel)
    lines += proxy_lines(out, rel)
    try:
        lines += ["", *estimate_section([(f"this run's config (`{cfg.out}/config.yaml`)", cfg)])]
    except (KeyError, ConfigError, FileNotFoundError) as error:  # no unit costs for this config's suites
        lines += ["", f"(no time estimate: {error})"]
    page.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(page, "\n".join(lines) + "\n")


def corpus_lines(out: Path, rel: Callable[[Path], str]) -> list[str]:
    """The corpus composition table (from corpus/composition.json), or nothing before it exists."""
    comp_path = out / "corpus" / "composition.json"
    if not comp_path.is_file():
        return []
    comp = json.loads(comp_path.read_text())
    lines = ["", "## Pre-training corpus", "",
             f"{comp['episodes']} episodes, {comp['frames']} frames; episode seeds avoid every evaluation seed "
             f"({comp['evaluation_seeds_avoided'][0]}-{comp['evaluation_seeds_avoided'][1]}). Composition: "
             f"`{rel(comp_path)}`.", "",
             "| simulator | task:motion | recorded fps | action noise | episodes | frames | seeds |",
             "|---|---|---|---|---|---|---|"]
    for part in comp["parts"]:
        for task, info in part["tasks"].items():
            seeds = info["seeds"]
            span = f"{seeds[0]}-{seeds[-1]}" if seeds else "-"
            lines.append(f"| {part['suite']} | {task} | {info['fps']} | {part['action_noise']} | {info['episodes']} | "
                         f"{info['frames']} | {span} |")
    return lines


def sizing_lines(out: Path, rel: Callable[[Path], str]) -> list[str]:
    """The sizing table (sizing.json, published next to the page) and this scale against the paper's, or nothing
    without sizing."""
    sizing_path = out / "sizing.json"
    if not sizing_path.is_file():
        return []
    lines = ["", "## Sizing (episodes per evaluation from measured variance)", "",
             "A pilot of the rows that matter, the random-init floor and the state control, is evaluated on each suite's "
             "tasks; the larger of their per-episode stds (normalised points, pooled within tasks) gives the episodes per "
             "evaluation at which the suite average's paired difference has a 95% half-width at most the target (variance "
             "of a paired episode difference <= 2 std^2; `eval.benchmark.episodes_for`), clipped to the configured range. "
             f"Record: [sizing.json]({rel(sizing_path)}).", "",
             "| suite | pilot rows: mean, std (tasks, episodes) | rule | needed | chosen | tasks x seeds | half-width | target |",
             "|---|---|---|---|---|---|---|---|"]
    sizing = json.loads(sizing_path.read_text())
    for suite, s in sizing.items():
        rows = s.get("rows") or {"floor": {"mean": s.get("floor_mean", 0.0), "std": s["std"],  # a sizing.json of before the pilot
                                           "tasks": s.get("measured_tasks", 0), "episodes": s.get("measured_episodes", 0)}}
        pilot = "; ".join(f"{n}: {r['mean']:.1f}, {r['std']:.1f} ({r['tasks']}, {r['episodes']})" for n, r in rows.items())
        lines.append(f"| {suite} | {pilot} | {s['rule']} | {s['needed']} | {s['episodes']} | "
                     f"{s['tasks']} x {s['seeds']} | {s['half_width']:.1f} | {s['target']} |")
    return lines + ["", *scale_lines(sizing)]


def report_jobs(cfg: BenchmarkConfig, results: Sequence[Path]) -> list[tuple[list[Path], str, str, str]]:
    """The benchmark's `stp report`s, (results files, folder, baseline, page title): every encoder against the
    baseline, and STP - MAE on the same episodes, frozen and post-pre-trained, over all suites (`mae-post` /
    `stp-post` are one row each: a family with one checkpoint per suite). `results`: out/bc/SUITE/NAME/results.jsonl."""
    def named(*names: str) -> list[Path]:
        return [r for r in results if r.parent.name in names]

    return [(list(results), "report", cfg.baseline, f"Results (`stp report`, baseline {cfg.baseline})"),
            (named("mae", "stp"), "report_stp_vs_mae", "mae", "STP vs MAE (paired, baseline mae)"),
            (named("mae-post", "stp-post"), "report_stp-post_vs_mae-post", "mae-post",
             "STP post-PT vs MAE post-PT (paired, baseline mae-post)")]


def report_lines(cfg: BenchmarkConfig, out: Path, rel: Callable[[Path], str]) -> list[str]:
    """The verdict, the records, every `stp report` of the run with its plots, and the attention maps."""
    lines = []
    results = sorted(out.glob("bc/*/*/results.jsonl"))
    if results:
        lines += ["", *verdict_lines(cfg, results, out)]
        lines += ["", "Records (reproduce every table: `stp report " + " ".join(rel(r) for r in results)
                  + f" --baseline {cfg.baseline}" + (f" --reps {cfg.bootstrap_reps}" if cfg.bootstrap_reps != 5000 else "") + "`)."]
    for _, folder, _, title in report_jobs(cfg, results):
        report = out / folder / "report.md"
        if not report.is_file():
            continue
        lines += ["", f"## {title}", ""]
        lines += [report.read_text().replace("\n## ", "\n### ").replace("## BC results", "### BC results"), ""]
        lines += [f"![{plot.stem}]({rel(plot)})" for plot in sorted((out / folder).glob("*.png"))]
    attention = sorted((out / "attention").glob("*/attention.png"))
    if attention:
        lines += ["", "## Attention maps ([CLS], last layer; rows: encoders)", ""]
        lines += [f"{a.parent.name}: ![{a.parent.name}]({rel(a)})" for a in attention]
    return lines


REPORT_START, REPORT_END = "## Verdict", "## Time estimate per stage"  # the page's report sections lie between


def rereport(cfg: BenchmarkConfig, page: Path, command: str) -> None:
    """Redo the report sections of a written page (the verdict, every `stp report` with its plots, the attention
    links) from the records published next to it (PAGE's folder: bc/SUITE/NAME/results.jsonl) with the current
    report code; the rest of the page is kept. The records are unchanged: this is how report code changes reach
    a committed page without rerunning the benchmark. `command`: how this was run (the page says so)."""
    from eval.report import write_report

    assets = page.with_suffix("")
    results = sorted(assets.glob("bc/*/*/results.jsonl"))
    text = page.read_text() if page.is_file() else ""
    if not results or REPORT_START not in text or REPORT_END not in text:
        raise ConfigError(f"{page}: not a benchmark page with records in {assets}/bc/SUITE/NAME/results.jsonl "
                          f"and its sections {REPORT_START!r} ... {REPORT_END!r}")
    for paths, folder, baseline, _ in report_jobs(cfg, results):
        shutil.rmtree(assets / folder, ignore_errors=True)  # plots of an older report layout go too
        if any(p.parent.name == baseline for p in paths):  # a pair without its baseline's records has no report
            write_report(paths, out=assets / folder, baseline=baseline, reps=cfg.bootstrap_reps)
    lines = report_lines(cfg, assets, lambda path: os.path.relpath(path, page.parent))
    head, rest = text.split(REPORT_START, 1)
    heading, body = "\n".join(lines).strip("\n").split("\n", 1)
    body = (f"{heading}\n\nThe report sections (this one to the attention maps) were redone on {time.strftime('%Y-%m-%d')} "
            f"from the records committed next to this page with the report code of that day (`{command}`); the runs "
            f"are those of the date above.\n{body}")
    write_text_atomic(page, head.rstrip("\n") + "\n\n" + body + "\n\n" + REPORT_END + rest.split(REPORT_END, 1)[1])


PAPER_GAPS = (4.1, 3.9)  # STP paper Table 1: STP - MAE on the weighted average, frozen (59.6 -> 63.7) and post-PT (72.5 -> 76.4)


PAPER_GAP_HALF_WIDTH = 4.0  # the half-width that resolves a gap of about that size


def scale_lines(sizing: dict[str, Any]) -> list[str]:
    """Markdown: this run's scale against the paper's, and the episodes a paper-sized gap would need."""
    lines = ["## What this scale can and cannot say", "",
             "It can say whether a pre-trained encoder's frozen features beat random init of the same architecture on "
             "these tasks at this budget, where the controls show that the protocol could tell (state beats blind; "
             "the positive control beats random init), and when pre-training moves the proxies (the curves above). "
             "It cannot reproduce or refute the paper's Table 1: another scale of model, data, steps and evaluation "
             "(below), so a null here says that this budget does not reach the effect, not that there is none; and "
             "a paper-sized STP - MAE gap is below what these episodes resolve.", "",
             "The STP paper pre-trains ViT-B/16 at 224 px on 3.8M EgoClip clips for 50 epochs at batch 4096 (its Table 4), "
             "and evaluates with 25-50 episodes x 3 seeds per task. Here: ViT-tiny, 112 px, a sim-rendered corpus and the "
             "steps in the pre-training table. The paper's STP - MAE gaps are small: "
             f"+{PAPER_GAPS[0]} (frozen) and +{PAPER_GAPS[1]} (post-pre-trained) on its weighted average (Table 1). "
             "Resolving a gap that size (95% half-width at most the gap) with this run's floor variance and tasks x seeds "
             "would take, per evaluation:", "",
             f"| suite | floor std | tasks x seeds | episodes for a half-width of {PAPER_GAP_HALF_WIDTH:g} points | this run's episodes | its half-width |",
             "|---|---|---|---|---|---|"]
    for suite, s in sizing.items():
        lines.append(f"| {suite} | {s['std']:.1f} | {s['tasks']} x {s['seeds']} | "
                     f"{episodes_for(s['std'], s['tasks'], s['seeds'], PAPER_GAP_HALF_WIDTH)} | {s['episodes']} | {s['half_width']:.1f} |")
    lines += ["", "(The bound assumes uncorrelated paired episodes; shared scenes make the true interval narrower, and "
              "seed-to-seed BC variance, which it leaves out, wider.)"]
    return lines


def verdict_lines(cfg: BenchmarkConfig, results: Sequence[Path], out: Path | None = None) -> list[str]:
    """Markdown: per suite, every pre-trained encoder's paired difference to the floor and STP - MAE (frozen and
    post-pre-trained), at the last evaluation, and whether the decisiveness target is met; with the run folder
    `out` (its bc/, proxies/ and sizing.json), why each suite that does not decide does not."""
    from eval.records import read_records
    from eval.report import collect_runs, comparisons, paired

    runs, _ = collect_runs(read_records(results))
    # The comparison over all suites, as `stp report` builds it from the same records: the paired bootstrap
    # resamples every suite's tasks together, so the verdict's intervals are the report tables' numbers.
    found = comparisons(runs)
    pairs = [(name, cfg.baseline) for name in ("mae", "stp", "mae-post", "stp-post", MASKVIT)]
    pairs += [("stp", "mae"), ("stp-post", "mae-post")]
    pairs += [(POSITIVE, cfg.baseline), ("state", "blind")]  # the controls: the protocol's power, not counted below
    lines = ["## Verdict (last evaluation, paired on identical episode seeds)", "",
             "Suite averages of the paired difference (points, 0-100; DMControl: score), 95% stratified-bootstrap "
             "interval over episodes within tasks (rliable), and P(improvement): the numbers of the paired tables "
             "below. \"decides\": the interval excludes zero. The last two rows per suite are the controls: the "
             f"positive control ({POSITIVE}) against {cfg.baseline} shows that the evaluation detects a better "
             "representation, state against blind that the task needs what the frames show; they do not count for "
             "the target.",
             "", "| suite | encoder | vs | difference [95%] | decides | P(improvement) [95%] |", "|---|---|---|---|---|---|"]
    decided: dict[str, list[str]] = {}
    cells: dict[tuple[str, str, str], Any] = {}  # (suite, row, baseline row) -> the suite's paired cell
    done: dict[tuple[int, Any, Any], Any] = {}  # one paired bootstrap per (comparison, baseline row, row): all its suites
    for run in cfg.suites:
        holding = [c for c in found if run.suite in c.suites]
        if not holding:
            continue
        if len(holding) != 1:
            lines.append(f"| {run.suite} | - | - | {len(holding)} protocols among its results: not compared | - | - |")
            continue
        comparison = holding[0]
        # one checkpoint per name and suite; a control row is found by its name with or without " (control)"
        rows = {r.name.removesuffix(" (control)"): r.row for r in comparison.runs() if r.suite == run.suite}
        for name, base in pairs:
            if name not in rows or base not in rows:
                continue
            key = (found.index(comparison), rows[base], rows[name])
            result = done[key] = done.get(key) or paired(comparison, rows[base], rows[name], "last", cfg.bootstrap_reps)
            cell = result.suites.get(run.suite)
            if cell is None:
                own = [f for f in result.failures if f.startswith(f"{run.suite}/")]  # the bootstrap covers every suite
                lines.append(f"| {run.suite} | {name} | {base} | not paired: {'; '.join(own) or 'no shared seeds'} | - | - |")
                continue
            cells[run.suite, name, base] = cell
            decides = cell.low > 0 or cell.high < 0
            if decides and base == cfg.baseline and name != POSITIVE:
                decided.setdefault(run.suite, []).append(name)
            poi = result.poi.get(run.suite)
            lines.append(f"| {run.suite} | {name} | {base} | {cell.mean:+.1f} [{cell.low:+.1f}, {cell.high:+.1f}] | "
                         f"{'yes' if decides else 'no'} | {'-' if poi is None else f'{poi[0]:.2f} [{poi[1]:.2f}, {poi[2]:.2f}]'} |")
    met = len(decided) >= 2
    run = [r.suite for r in cfg.suites]
    scope = "" if len(run) >= 3 else f"; this run evaluates {len(run)} of them ({', '.join(run)}), the config's header says why"
    lines += ["", f"Target (a pre-trained encoder's interval against {cfg.baseline} excludes zero on the suite average in "
              f"at least two of the three suites{scope}): **{'met' if met else 'not met'}**; suites where one does: "
              + (", ".join(f"{s} ({', '.join(n)})" for s, n in decided.items()) or "none") + "."]
    return lines + (why_lines(cfg, out, cells, [r.suite for r in cfg.suites if r.suite not in decided]) if out else [])


def why_lines(cfg: BenchmarkConfig, out: Path, cells: dict[tuple[str, str, str], Any], suites: Sequence[str]) -> list[str]:
    """Markdown: for each suite where no pre-trained encoder decides, what the controls and proxies say of why: the
    headroom between the floor and the state control, whether the positive control decides (the evaluation's
    power), the episodes that would resolve its gain (sizing's floor std), and the pre-training steps at which the
    proxy curves reach it."""
    proxies = read_proxies(out)
    sizing_path = out / "sizing.json"
    sizing = json.loads(sizing_path.read_text()) if sizing_path.is_file() else {}
    found = budgets(proxies, cfg.baseline, POSITIVE)
    lines = []
    for suite in suites:
        rows = [(name, cell) for (s, name, base), cell in cells.items()
                if s == suite and base == cfg.baseline and name != POSITIVE]
        if not rows:
            continue
        success = final_success(out, suite)
        floor, state = success.get(cfg.baseline), success.get("state")
        half = max((c.high - c.low) / 2 for _, c in rows)
        text = f"- **{suite}**: no pre-trained encoder's interval excludes zero (95% half-widths up to {half:.1f} points)."
        if floor is not None and state is not None:
            text += f" Headroom: {cfg.baseline} reaches {floor:.1f} against the state control's {state:.1f} ({state - floor:.1f} points)."
        positive = cells.get((suite, POSITIVE, cfg.baseline))
        if positive is None:
            text += " No positive control was run, so the evaluation's power here is not shown."
        elif positive.low > 0:
            text += (f" The positive control beats {cfg.baseline} ({positive.mean:+.1f} [{positive.low:+.1f}, "
                     f"{positive.high:+.1f}]) and no pre-trained encoder does: pre-training at this budget does not reach it.")
        else:
            text += (f" The positive control does not decide either ({positive.mean:+.1f} [{positive.low:+.1f}, "
                     f"{positive.high:+.1f}]): at these episodes the evaluation does not show a better representation here.")
            s = sizing.get(suite)
            gain = positive.mean
            if s and gain > 0:
                need = episodes_for(s["std"], s["tasks"], s["seeds"], gain)
                text += (f" Resolving a gain of its size ({gain:.1f} points) at the floor's std {s['std']:.1f} would take "
                         f"{need} episodes per evaluation ({s['tasks']} x {s['seeds']} tasks x seeds; this run: {s['episodes']}).")
        steps = [f"{b['objective']} {budget_text(b)}" + ("" if b["reached"] is not None or b["needed"] is None else " steps (extrapolated)")
                 for b in found if b["suite"] == suite and np.isfinite(b["goal"])]
        if steps:
            last = max(b["step"] for b in found if b["suite"] == suite)
            text += (f" Proxy curves (state-probe R^2, the positive control's gain as the goal; this run pre-trains "
                     f"{last} steps): {'; '.join(steps)}.")
        lines.append(text)
    return ["", "Why a suite does not decide (from the controls and the proxies):", "", *lines] if lines else []


def write_plan(page: Path) -> None:
    """The page before any run: how to run, what runs, the estimates (the run replaces it with its results)."""
    from stp.config import load_config

    lines = [*section("plan-head", page=page), *section("how-to-run"), *section("what-it-runs"),
             *estimate_section([(f"configs/{name}.yaml", load_config(BenchmarkConfig, name))
                                for name in ("benchmark/cpu", "benchmark/cpu_reduced")]),
             *section("plan-tail")]
    write_text_atomic(page, "\n".join(lines))
