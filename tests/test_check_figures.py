"""benchmarks/check_figures.py: the figures of a Markdown page and the sources each section names."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import check_figures  # noqa: E402


def test_sections_list_figures_with_their_commands_and_records(tmp_path):
    (tmp_path / "runs.jsonl").write_text('{"value": 1}\n')
    page = tmp_path / "page.md"
    page.write_text(
        "# Title\n\n## Speed\nThe loop runs at 97.3 steps/s, 1.24x the old one.\n```\n"
        "OMP_NUM_THREADS=1 .venv/bin/python benchmarks/rollout.py\nmetaworld: 97.3 steps/s\n```\n"
        "Records: runs.jsonl and gone.jsonl.\n\n### A table under it\n| row | a |\n|---|---|\n| x | 53.3 [26.7, 80.0] |\n\n"
        "## Claims\nIt is 2.5x faster (an uncommitted probe).\n\n"
        "## Annotated\nDemo: 66.7 / 66.7 (5.8 min).\n<!-- figures: make demo | records: runs.jsonl -->\n\n"
        "## Settings only\nViT-tiny at 112 px, seed 100, 2026-12-18.\n")
    found = {s.title: s for s in check_figures.sections(page)}
    assert set(found) == {"Speed", "Claims", "Annotated"}  # no figures in "Settings only"
    speed = found["Speed"]
    assert {"97.3 steps/s", "1.24x", "53.3 [26.7, 80.0]"} <= set(speed.figures)  # the subsection's table counts too
    assert speed.commands == ["OMP_NUM_THREADS=1 .venv/bin/python benchmarks/rollout.py"]
    assert speed.records == [str(tmp_path / "runs.jsonl")] and speed.missing_records == ["gone.jsonl"]
    assert speed.status == "ok"
    assert found["Claims"].status == "no command and no records"
    assert found["Annotated"].commands == ["make demo"] and found["Annotated"].status == "ok"


def test_every_page_of_the_repository_is_listed(capsys):
    assert check_figures.main([]) == 0
    printed = capsys.readouterr().out
    assert "README.md > " in printed and "docs/evaluation.md > " in printed
    assert "sections with" in printed.splitlines()[-1]


def test_maskvit_memory_table_is_the_committed_records_table():
    """docs/maskvit.md's memory table is what benchmarks/maskvit_speed.py --table prints from the committed records,
    each figure the median of >= 3 runs with its spread."""
    import json

    import maskvit_speed

    root = Path(__file__).resolve().parents[1]
    for name in ("maskvit_memory_64dim.json", "maskvit_memory_768dim.json"):  # the CPU size and the paper's width
        record = json.loads((root / "docs" / "examples" / name).read_text())
        assert record["args"]["runs"] >= 3 and "MALLOC_MMAP_THRESHOLD_" in record["machine"]["memory_method"]
        for variant in record["args"]["variants"]:
            peak = record["attention"][variant]["peak_mb"]
            assert len(peak["runs"]) == record["args"]["runs"] and peak["min"] <= peak["median"] <= peak["max"]
        assert maskvit_speed.markdown_table(record) in (root / "docs" / "maskvit.md").read_text(), name
