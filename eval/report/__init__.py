"""Result tables, paired comparisons and plots from BC results JSONL files (`stp report`).

The layout is the STP paper's Table 1: per task, the average per suite, and the weighted average
over suites (weights = number of tasks, i.e. the mean over all tasks, which is how the paper's WA
column is computed). Two selections per run (one run = one encoder x suite x task x BC seed):
- best: the run's evaluation with the highest value (the papers' `highest_success` convention; a
  max over noisy evaluations, so optimistically biased),
- last: the final evaluation.

Identity. A row is an encoder identity, `(encoder hash, mode)`, never its display name: two
checkpoints that share a name are two rows, labelled `name [hash8]`. Runs are compared only under
one protocol: records are grouped by (suite, profile, protocol) into comparisons that are reported
separately, and one task's runs on two demo sets (`demos.hash`, or root / episodes / frames) are
refused. Records are deduplicated on (run_id, epoch), keeping the latest (a rerun); only complete
runs (a record with `final: true`) count, the others are listed as incomplete.

Statistics (rliable; Agarwal et al. 2021, "Deep RL at the edge of the statistical precipice"):
- a cell is the mean over the selected evaluation's episodes of all seeds, with a 95% stratified
  bootstrap interval (percentile) that resamples episodes within each task; records without
  per-episode outcomes fall back to resampling seed means;
- IQM: the interquartile mean of the run scores (seeds x tasks), with >= 4 runs;
- `--baseline NAME`: per task, suite and overall (WA), the paired difference to the baseline
  (pairs: same task, BC seed and episode seed, so the same scene and demos) with a 95% stratified
  bootstrap interval over the pairs, and rliable's probability of improvement over run scores;
  pairs whose episode seeds, demos, protocol or encoder input differ are refused, naming why;
- performance profiles of the run scores with 95% intervals (profile.png).
Bootstraps use a fixed seed, so a report is reproducible.

Modules: runs.py (records -> runs -> comparisons), stats.py (rliable intervals), tables.py (cells, Markdown,
paired differences), plots.py (PNGs), writer.py (`write_report`, the `stp report` command). The record itself
(schema, reader) is eval/records.py.
"""

from eval.records import read_records
from eval.report.plots import plot, plot_paired, plot_profiles
from eval.report.runs import SELECTIONS, Comparison, Run, collect_runs, comparisons, single_comparison
from eval.report.stats import BOOTSTRAP_REPS, POI_REPS, estimate, estimate_all, iqm, probability_of_improvement
from eval.report.tables import Cell, Paired, Table, build_table, find_baseline, markdown, paired, paired_markdown
from eval.report.writer import register, videos_markdown, write_report

__all__ = ["BOOTSTRAP_REPS", "POI_REPS", "SELECTIONS", "Cell", "Comparison", "Paired", "Run", "Table", "build_table",
           "collect_runs", "comparisons", "estimate", "estimate_all", "find_baseline", "iqm", "markdown", "paired",
           "paired_markdown", "plot", "plot_paired", "plot_profiles", "probability_of_improvement", "read_records",
           "register", "single_comparison", "videos_markdown", "write_report"]
