"""`make benchmark-cpu` / `stp benchmark`: random init vs MAE vs STP (frozen and post-pre-trained) and the MaskViT trunk.

    corpus (MetaWorld + DMControl + Kitchen motions, eval/suites/motions.py) -> composition.json
      -> demos of each suite's evaluation tasks
      -> sizing: per-episode variance of the random-init floor -> episodes per evaluation (sizing.json)
      -> tiny MAE and tiny STP pre-trained alike (configs/pretrain/bench_{mae,stp}.yaml)
      -> post-pre-training of both on each suite's demos (Table 5), each with its own objective
      -> (optional) the MaskViT trunk (`stp maskvit` videos / tokenizer / train)
      -> frozen BC of every encoder on every task and seed, identical episode seeds
      -> `stp report --baseline` (paired differences to the baseline), `stp attention`
      -> the results page (docs/results-cpu.md) with the commands, machine and wall time of every stage

Every stage runs real `stp` commands (in this process, through stp.cli.main) and, when it ends,
appends {stage, commands, inputs, seconds, ...} to `{out}/stages.jsonl`; a rerun skips the stages recorded
there with the same inputs (the hash of the config parts the stage is made of; the commands themselves resume:
`stp pretrain --resume`, `stp bc` skips finished runs, `stp demos` keeps finished episodes). A stage whose inputs
changed runs again if it rewrites its outputs (reports, probes, the page) and otherwise stops the run with a
one-line error, since appended results or resumed training would mix both configs; a new suite only adds stages. Configured by configs/benchmark/{cpu,smoke}.yaml.

Modules: config.py (BenchmarkConfig), runner.py (stages run once), seeds.py (seed checks), sizing.py (episodes from
the floor's variance), pipeline.py (`run_benchmark`), page.py + page.md (the results page and its fixed text),
costs.py (time estimate, unit costs), command.py (`stp benchmark`; `python -m eval.benchmark` is __main__.py).
"""

from eval.benchmark.command import register
from eval.benchmark.config import MASKVIT, BenchmarkConfig, CorpusPart, Sizing, SuiteRun, same_images, suite_protocol
from eval.benchmark.costs import estimate, estimate_section, measure_costs
from eval.benchmark.page import machine, scale_lines, verdict_lines, write_page, write_plan
from eval.benchmark.pipeline import composition, run_benchmark
from eval.benchmark.runner import STAGE_LOG, Runner
from eval.benchmark.seeds import check_corpus, evaluation_seeds
from eval.benchmark.sizing import Z95, episodes_for, size_episodes

__all__ = ["MASKVIT", "STAGE_LOG", "Z95", "BenchmarkConfig", "CorpusPart", "Runner", "Sizing", "SuiteRun", "check_corpus",
           "composition", "episodes_for", "estimate", "estimate_section", "evaluation_seeds", "machine", "measure_costs",
           "register", "run_benchmark", "same_images", "scale_lines", "size_episodes", "suite_protocol", "verdict_lines",
           "write_page", "write_plan"]
