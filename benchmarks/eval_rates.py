"""Env steps per second of the BC evaluations in results records (episodes x mean episode length / eval_time).

    .venv/bin/python benchmarks/eval_rates.py docs/results-cpu/bc/*/*/results.jsonl

Per suite: the number of evaluations and their min / median / max rate, as they ran inside `stp bc`
(machine load included; the records say which worker count and rollout schedule they used).
"""

from __future__ import annotations

import argparse
import glob
from collections import defaultdict

import numpy as np

from eval.records import BCRecord, load_records


def eval_rate(record: BCRecord) -> float:
    """Env steps per second of one evaluation record (episodes x mean episode length / eval_time)."""
    return record.episodes * record.episode_length / record.eval_time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("results", nargs="*", help="results.jsonl files written by stp bc (default: the committed "
                        "CPU benchmark's, docs/results-cpu/bc/*/*/results.jsonl)")
    args = parser.parse_args()
    args.results = args.results or sorted(glob.glob("docs/results-cpu/bc/*/*/results.jsonl"))
    rates: dict[str, list[float]] = defaultdict(list)
    for path in args.results:
        for record in load_records(path):
            rates[record.suite].append(eval_rate(record))
    for suite, values in rates.items():
        print(f"{suite}: {len(values)} evaluations, {np.min(values):.1f} / {np.median(values):.1f} / {np.max(values):.1f} "
              "env steps/s (min / median / max)")


if __name__ == "__main__":
    main()
