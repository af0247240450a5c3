"""The figures of README.md and docs/*.md and their sources: per section, the measured numbers, the commands
that produced them and the committed records they come from.

    .venv/bin/python benchmarks/check_figures.py              # every section with figures
    .venv/bin/python benchmarks/check_figures.py --missing    # only sections lacking a command or a record
    .venv/bin/python benchmarks/check_figures.py --strict     # exit 1 if a section has figures and no command

Sections are the level-2 headings (`## ...`) with everything under them; a level-1 heading's sources
cover its level-2 sections. A figure is a number with a unit of measurement (s, ms, min, h, MB, GB, KB, %, x, steps/s, img/s, ...) or a
table cell holding a number (intervals included); section numbers, dates, versions, seeds and sizes given
as settings (px, dim, blocks) are not counted. A section's commands are the lines of its code blocks
and `inline code` that run something (stp, make, python, .venv/bin/python, OMP_NUM_THREADS=..., bash
benchmarks/...); its records are the repository paths it names (docs/..., configs/..., *.jsonl, *.json)
that exist in this checkout, and missing ones are listed as such. A section can name sources the text
does not: an HTML comment `<!-- figures: COMMAND | records: PATH, PATH -->`.
"""

from __future__ import annotations

import argparse
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
UNIT = r"(?:ms|s|min|h|MB|GB|KB|MiB|GiB|KiB|%|x|steps/s|img/s|images/s|clips/s|env steps/s|frames/s|dB)"
MEASURED = re.compile(rf"(?<![\w.\-/])[+-]?\d+(?:\.\d+)?(?:e[+-]?\d+)?\s?{UNIT}(?![\w/])")
CELL_NUMBER = re.compile(r"^\s*[+-]?\d+(?:\.\d+)?(?:\s*\[[^\]]+\])?\s*(?:%|x|s|ms|MB|GB)?\s*$")
COMMAND = re.compile(r"^\s*(?:[A-Z_]+=\S+\s+)*(?:nice\s+(?:-n\s*\d+\s+)?)?(?:time\s+)?"
                     r"(?:stp|make|python3?|\.venv/bin/\w+|bash|/usr/bin/time)\b[^\n]*")
PATH = re.compile(r"(?<![\w/.])((?:[\w.\-*{}]+/)+[\w.\-*{}]+\.(?:jsonl|json|csv|png|md|txt)|[\w\-]+\.(?:jsonl|json))")
# Run folders whose records are committed elsewhere: the CPU benchmark's pages name its run folder, whose
# records and plots are copied to docs/results-cpu/ (docs/results-cpu.md, "Verdict": the records line).
RECORD_COPIES = {"runs/benchmark_cpu_reduced/": "docs/results-cpu/"}
ANNOTATION = re.compile(r"<!--\s*figures:\s*(.*?)\s*(?:\|\s*records:\s*(.*?))?\s*-->", re.S)


@dataclass
class Section:
    file: str
    title: str
    level: int = 0
    parent: "Section | None" = None
    figures: list[str] = field(default_factory=list)
    commands: list[str] = field(default_factory=list)
    records: list[str] = field(default_factory=list)
    missing_records: list[str] = field(default_factory=list)

    def all(self, name: str) -> list[str]:
        """This section's commands or records and those of the sections it is under (their sources cover it)."""
        own = getattr(self, name)
        return own + (self.parent.all(name) if self.parent else [])

    @property
    def path(self) -> str:
        return f"{self.parent.path} > {self.title}" if self.parent and self.parent.level else self.title

    @property
    def status(self) -> str:
        if not self.figures:
            return "no figures"
        lacks = [name for name, have in (("command", self.all("commands")), ("records", self.all("records"))) if not have]
        return "ok" if not lacks else "no " + " and no ".join(lacks)


def _display(path: Path) -> str:
    """`path` relative to the repository when it is inside it."""
    try:
        return str(path.resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


def _record_path(text: str, base: Path = ROOT) -> str | None:
    """The committed file a path in the text names (globs allowed), or None when nothing in the checkout matches."""
    text = text.rstrip(".,;:)`'\"")
    for run_folder, copy in RECORD_COPIES.items():
        text = copy + text[len(run_folder):] if text.startswith(run_folder) else text
    if "{" in text:
        text = re.sub(r"\{[^}]*\}", "*", text)
    if any(ch in text for ch in "*?"):
        matches = [m for root in (ROOT, base) for m in root.glob(text)]
        return str(Path(_display(matches[0])).parent / Path(text).name) if matches else None
    for candidate in (ROOT / text, base / text, ROOT / "docs" / "examples" / text):
        if candidate.is_file():
            return _display(candidate)
    return None


def _figures(line: str) -> list[str]:
    found = [m.group(0).strip() for m in MEASURED.finditer(line)]
    if line.lstrip().startswith("|") and not re.match(r"^\s*\|[\s|:-]+\|\s*$", line):
        cells = [c.strip() for c in line.strip().strip("|").split("|")][1:]  # the first cell names the row
        found += [c for c in cells if CELL_NUMBER.match(c)]
    return found


def sections(path: Path) -> list[Section]:
    """The sections (headings of any level) of one Markdown file with their figures and sources."""
    rel = _display(path)
    out = [Section(rel, "(top)")]
    in_code = False
    text = path.read_text()
    for line in text.splitlines():
        if line.startswith("```"):
            in_code = not in_code
            continue
        heading = re.match(r"^(#{1,6}) ", line)
        if not in_code and heading:
            level, parent = len(heading.group(1)), out[-1]
            while parent.parent is not None and parent.level >= level:
                parent = parent.parent
            out.append(Section(rel, line.lstrip("#").strip(), level, parent))
            continue
        section = out[-1]
        annotation = ANNOTATION.search(line)
        if annotation:
            section.commands.append(annotation.group(1))
            for item in (annotation.group(2) or "").split(","):
                if item.strip():
                    (section.records if _record_path(item.strip(), path.parent) else section.missing_records).append(item.strip())
            continue
        if in_code or line.startswith("    "):
            if COMMAND.match(line):
                section.commands.append(line.strip())
            else:
                section.figures += [f for f in _figures(line)]
        else:
            section.commands += [c for c in re.findall(r"`([^`]+)`", line) if COMMAND.match(c)]
            section.figures += _figures(re.sub(r"`[^`]*`", "", line))
        for name in PATH.findall(line):
            found = _record_path(name, path.parent)
            if found and found.endswith((".jsonl", ".json", ".csv", ".md", ".png", ".txt")) and found != rel:
                section.records.append(found)
            elif not found and name.endswith((".jsonl", ".json")):
                section.missing_records.append(name)
    units: dict[int, Section] = {}  # a level-2 section with everything under it: one topic, its figures and sources
    for section in out:
        unit = section
        while unit.level > 2 and unit.parent is not None:
            unit = unit.parent
        if unit is not section:
            for name in ("figures", "commands", "records", "missing_records"):
                getattr(unit, name).extend(getattr(section, name))
        units[id(unit)] = unit
    for unit in units.values():
        for name in ("commands", "records", "missing_records"):
            setattr(unit, name, list(dict.fromkeys(getattr(unit, name))))
    return [u for u in units.values() if u.figures]


def pages(root: Path = ROOT) -> list[Path]:
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--missing", action="store_true", help="only sections lacking a command or a record")
    parser.add_argument("--strict", action="store_true", help="exit 1 if a section has figures and no command")
    parser.add_argument("--examples", type=int, default=4, help="figures shown per section")
    args = parser.parse_args(argv)
    found = [s for page in pages() for s in sections(page)]
    for s in found:
        if args.missing and s.status == "ok":
            continue
        print(f"{s.file} > {s.path}: {len(s.figures)} figures ({', '.join(s.figures[:args.examples])}"
              f"{', ...' if len(s.figures) > args.examples else ''}) -- {s.status}")
        commands, records = list(dict.fromkeys(s.all("commands"))), list(dict.fromkeys(s.all("records")))
        for command in commands[:3]:
            print(f"    command: {command[:150]}")
        if len(commands) > 3:
            print(f"    ... {len(commands) - 3} more commands")
        for record in records[:4]:
            print(f"    records: {record}")
        if len(records) > 4:
            print(f"    ... {len(records) - 4} more records")
        for record in s.missing_records[:3]:
            print(f"    records NOT in the checkout: {record}")
        if len(s.missing_records) > 3:
            print(f"    ... {len(s.missing_records) - 3} more not in the checkout")
    counts = {status: sum(s.status == status for s in found) for status in dict.fromkeys(s.status for s in found)}
    print(f"\n{len(found)} sections with {sum(len(s.figures) for s in found)} figures: "
          + ", ".join(f"{n} {status}" for status, n in counts.items()))
    return 1 if args.strict and any(not s.all("commands") for s in found) else 0


if __name__ == "__main__":
    sys.exit(main())
