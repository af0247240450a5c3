"""`stp demo` end to end at a tiny size: pre-train -> demos -> BC for two encoders -> report."""

import json

import pytest

from eval.collect import collect_demos
from eval.pipeline import EXPECTED, compare_with_documented, demo_means
from stp.cli import main
from stp.config import CONFIG_ROOT
from stp.io import read_jsonl

EXAMPLES = __import__("pathlib").Path(__file__).resolve().parents[1] / "docs" / "examples"


def test_demo_table_compared_with_the_documented_one_per_precision():
    """`make results-cpu`'s committed button-press-topdown records (bf16, the same encoders and protocol as the
    demo) give the README's bf16 demo table; against the fp32 table the differing cells are named."""
    records = read_jsonl(EXAMPLES / "results_cpu_metaworld.jsonl")
    for record in records:
        record["encoder"]["name"] = {"stp-tiny-corpus": "stp-tiny"}.get(record["encoder"]["name"], record["encoder"]["name"])
    means = demo_means(records, "button-press-topdown")
    assert {name: {k: round(v, 1) for k, v in cell.items()} for name, cell in means.items()} == {
        "stp-tiny": {"best": 66.7, "last": 60.0}, "random-init": {"best": 53.3, "last": 53.3}}
    expected = json.loads((CONFIG_ROOT / EXPECTED).read_text())
    assert set(expected["tables"]) == {"bf16", "fp32"}
    same, line = compare_with_documented(means, "bf16", expected)
    assert same and line.startswith("matches the documented bf16 table")
    same, line = compare_with_documented(means, "fp32", expected)
    assert not same
    assert "stp-tiny last 60.0 (documented 66.7)" in line and "paired last +6.7 (documented +13.3)" in line
    assert "random-init" not in line  # its cells agree
    assert compare_with_documented(means, "fp16", expected) == (False, "no documented table for precision fp16 (documented: bf16, fp32)")


@pytest.mark.slow
def test_default_pipeline_end_to_end_tiny(tmp_path, capsys):
    videos = tmp_path / "videos"
    collect_demos("metaworld", "reach", videos, num_episodes=2, base_seed=5000, cameras=("top_cap2",), image_size=64,
                  horizon=40, keep_failed=True, workers=1, progress=False)
    out = tmp_path / "demo"
    code = main([
        "demo", f"out={out}", "task=button-press-topdown", f"pretrain_data=[{videos}]", "workers=1",
        "pretrain_overrides=[max_steps=4, batch_size=4, data.image_size=64, data.num_workers=0, log_every=2,"
        " checkpoint_every=2, model.kwargs.depth=2]",
        "protocol_overrides=[image_size=64, num_demos=2, horizon=60, bc_epochs=2, bc_eval_every=1, episodes=2,"
        " bc_batch_size=32]",
        "seeds=[100]",
    ])
    assert code == 0
    printed = capsys.readouterr().out
    for stage in range(1, 6):
        assert f"[{stage}/5]" in printed
    assert (out / "pretrain" / "checkpoints" / "step_00000004" / "model.safetensors").is_file()
    assert (out / "demos" / "button-press-topdown" / "meta" / "info.json").is_file()
    records = [json.loads(line) for line in (out / "bc" / "results.jsonl").read_text().splitlines()]
    names = {r["encoder"]["name"] if isinstance(r["encoder"], dict) else r["encoder"] for r in records}
    assert len(names) == 2
    assert {r["epoch"] for r in records} == {1, 2}
    report = (out / "report" / "report.md").read_text()
    assert "button-press-topdown" in report and "stp-tiny" in report and "random-init" in report
    assert "Paired difference to `random-init`" in report  # same episode seeds: paired
    assert (out / "report" / "best.png").stat().st_size > 1000
    # A second run finds every stage complete and only rebuilds the report.
    assert main(["demo", f"out={out}", "task=button-press-topdown", f"pretrain_data=[{videos}]", "workers=1",
                 "pretrain_overrides=[max_steps=4, batch_size=4, data.image_size=64, data.num_workers=0,"
                 " model.kwargs.depth=2]",
                 "protocol_overrides=[image_size=64, num_demos=2, horizon=60, bc_epochs=2, bc_eval_every=1, episodes=2,"
                 " bc_batch_size=32]", "seeds=[100]"]) == 0
    printed = capsys.readouterr().out
    assert "already trained" in printed
    assert "precision: fp32" in printed or "precision: bf16" in printed
    assert "no documented table to compare with" in printed  # tiny overrides: not the documented configuration
    assert len((out / "bc" / "results.jsonl").read_text().splitlines()) == len(records)
