"""The BC result record: one line of `stp bc`'s results.jsonl, its schema, writer and reader.

One record per evaluation of one run (encoder x suite x task x BC seed x mode), appended as it comes.
Its episodes are named fields, in episode-seed order:

    {"seed": 100, "success": true, "success_any": true, "return": 812.3, "value": 100.0}

`value` is the episode's headline number on the 0-100 scale the report averages: success in % for
success suites, the protocol's score of the return (`SuiteProtocol.normalised_score`: return / 10, or a
percentage of the expert's return) for reward suites. With
several views (`views: per_view`) success and return are the means over the views.

Layout 1 (records written before 2026-12-18, e.g. the committed docs/results-cpu/) held each episode
as a positional row [seed, success, success_any, return] and no per-episode value; `read_records` and
`BCRecord.from_json` read both layouts, deriving a layout-1 value with the scale its writer used
(`layout1_score`: return / 10, or 100 x return / expert_return where score_kind is "expert"), so no
reader decodes rows by position.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Callable, Iterable

from stp.errors import DataError
from stp.io import append_jsonl, iter_jsonl, read_jsonl

LAYOUT1_SCORE_SCALE = 10.0  # layout-1 records: score = return / 10 for every reward suite (DMControl)
REQUIRED = ("run_id", "encoder", "suite", "task", "seed", "epoch", "value")
# SuiteProtocol fields on how a profile records its demos by default: no BC setting (a record names its demos by
# their hash, and their dataset says how they were recorded), so no record's protocol holds them; records of
# 2026-12-18 that do are read without them (eval.report.runs.task_protocol).
DEMO_RECIPE = ("demo_action_noise", "demo_noise_free_labels")


@dataclass(frozen=True)
class Episode:
    """One evaluation episode (or, with several views, the mean over the views on that episode seed)."""

    seed: int
    success: float  # at the last step (bool for one view, the fraction of views otherwise)
    success_any: float  # at any step
    return_: float  # the episode return (JSON key "return")
    value: float  # the headline number (0-100): 100 * success, or the suite's score of the return

    def to_json(self) -> dict[str, Any]:
        return {"seed": self.seed, "success": self.success, "success_any": self.success_any, "return": self.return_,
                "value": self.value}

    @classmethod
    def from_json(cls, row: Any, metric: str, score: Callable[[float], float]) -> "Episode":
        """A named episode, or a layout-1 row [seed, success, success_any, return] (its value from `metric` and
        `score`, the record's scale of a return)."""
        if isinstance(row, dict):
            ret = row["return"] if "return" in row else row["episode_return"]  # episodes_detail of rollout.summarize
            value = row.get("value")
            seed, success, success_any = row["seed"], row["success"], row.get("success_any", row["success"])
        else:
            seed, success, success_any, ret = row[:4]
            value = None
        if value is None:
            value = 100.0 * float(success) if metric == "success" else score(float(ret))
        return cls(int(seed), success, success_any, ret, float(value))


@dataclass
class BCRecord:
    """One evaluation of one BC run. Fields after the required ones are absent from some older records."""

    run_id: str
    encoder: dict[str, Any]  # {"name", "path", "hash", "precision", "image_size", "patch_size", "num_tokens"[, "settings"]}
    suite: str
    task: str
    seed: int  # the BC base seed: episode seeds seed, seed + 1, ...
    epoch: int
    value: float  # the headline number (0-100): success % or the suite's score, mean over episodes
    mode: str = "frozen"  # frozen | finetune
    views: str = "concat"
    cameras: list[str] = field(default_factory=list)
    episodes: int | None = None  # per evaluation
    episode_seeds: list[int] | None = None  # [first, last]
    epochs: int | None = None
    final: bool = False
    metric: str = "success"
    score_kind: str | None = None  # metric "score": the protocol's score ("return/10" or "expert")
    expert_return: float | None = None  # score_kind "expert": the expert's return over the horizon
    success: float | None = None  # % of episodes successful at the last step
    success_any: float | None = None
    score: float | None = None  # the suite's score of the mean return
    return_: float | None = None  # mean episode return (JSON key "return")
    episode_length: float | None = None
    train_loss: float | None = None
    heldout_action_error: float | None = None  # MSE / action variance on demo episodes after num_demos (eval/probe.py)
    heldout_episodes: int | None = None
    wall_time: float | None = None
    eval_time: float | None = None
    profile: str = "?"
    demos: dict[str, Any] = field(default_factory=dict)  # {"root", "hash", "episodes", "frames"[, "expert_success_rate"]}
    lr: float | None = None
    batch_size: int | None = None
    workers: int | None = None
    threads: int | None = None
    protocol: dict[str, Any] = field(default_factory=dict)  # the SuiteProtocol less tasks and seeds
    render: str | None = None
    rollout_schedule: Any = None
    time: str | None = None
    episode_results: list[Episode] | None = None  # None: not recorded (only seed means can be resampled)
    view_results: dict[str, dict[str, float]] | None = None  # per view set, with several
    extra: dict[str, Any] = field(default_factory=dict)  # keys this schema does not know, kept on a rewrite

    def to_json(self) -> dict[str, Any]:
        """The JSON object, keys in schema order; None fields left out, `return_` as "return"."""
        data: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "extra" or value is None:
                continue
            if f.name == "episode_results":
                value = [e.to_json() for e in value]
            data["return" if f.name == "return_" else f.name] = value
        return {**data, **self.extra}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> "BCRecord":
        """A record of either layout (see the module docstring); raises KeyError naming a missing required field."""
        missing = [k for k in REQUIRED if k not in data]
        if missing:
            raise KeyError(f"record lacks field(s) {missing}")
        names = {f.name for f in fields(cls)} - {"extra", "return_", "episode_results"}
        kwargs = {k: v for k, v in data.items() if k in names}
        extra = {k: v for k, v in data.items() if k not in names and k not in ("return", "episode_results")}
        rows = data.get("episode_results")
        episodes = [Episode.from_json(row, data.get("metric", "success"), functools.partial(layout1_score, data))
                    for row in rows] if rows else None
        return cls(**kwargs, return_=data.get("return"), episode_results=episodes, extra=extra)

    @property
    def outcomes(self) -> dict[int, float] | None:
        """Episode seed -> the episode's value, or None where episodes are not recorded."""
        if not self.episode_results:
            return None
        return {e.seed: e.value for e in self.episode_results}


def layout1_score(data: dict[str, Any], episode_return: float) -> float:
    """A layout-1 record's score of a return, as its writer computed it: 100 x return / the expert's return
    where `score_kind` is "expert", else return / 10."""
    if data.get("score_kind") == "expert":
        return 100.0 * episode_return / float(data["expert_return"])
    return episode_return / LAYOUT1_SCORE_SCALE


def as_record(record: BCRecord | dict[str, Any]) -> BCRecord:
    """A BCRecord from itself or its JSON object."""
    return record if isinstance(record, BCRecord) else BCRecord.from_json(record)


def write_record(path: str | Path, record: BCRecord) -> None:
    """Append `record` to a results JSONL file (one line, flushed: a kill loses at most that line)."""
    append_jsonl(path, record.to_json())


def results_file(path: str | Path) -> Path:
    """A results file, or the results.jsonl of a run folder."""
    path = Path(path)
    return path / "results.jsonl" if path.is_dir() else path


def load_records(path: str | Path) -> list[BCRecord]:
    """The records of one results file (none if it does not exist), as `stp bc` resumes from it: a line
    cut by a kill, or one that is not a record, is skipped (that evaluation is redone)."""
    records = []
    for data in read_jsonl(results_file(path)):
        try:
            records.append(BCRecord.from_json(data))
        except (KeyError, TypeError, ValueError):
            continue
    return records


def read_records(paths: Iterable[str | Path]) -> list[BCRecord]:
    """All records of the files (a folder means its results.jsonl), strictly: a missing or empty file, a line
    that is not a JSON object or a record without its required fields is a DataError naming file:line. A last
    line cut by a kill is skipped with a warning (stp.io.iter_jsonl): that evaluation is being redone."""
    records = []
    for path in paths:
        path = results_file(path)
        if not path.is_file():
            raise DataError(f"results file {path} not found")
        found = 0
        for number, data in iter_jsonl(path, strict=True):
            try:
                record = BCRecord.from_json(data)
            except KeyError as error:
                raise DataError(f"{path}:{number}: {error.args[0]}") from None
            except (TypeError, ValueError) as error:
                raise DataError(f"{path}:{number}: not a BC record ({error})") from None
            if not isinstance(record.encoder, dict) or not record.encoder.get("hash"):
                raise DataError(f"{path}:{number}: record's encoder has no hash (expected {{'name', 'path', 'hash'}}), "
                                f"got {record.encoder!r}")
            records.append(record)
            found += 1
        if not found:
            raise DataError(f"results file {path} holds no records (an empty file?)")
    return records
