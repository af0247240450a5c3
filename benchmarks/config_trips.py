"""How often `stp bc`'s config (and protocol) object returns to a module it had left (issue 27's goal: <= 6).

    .venv/bin/python benchmarks/config_trips.py [--demos DEMOS_ROOT] [--all-modules]

Runs a tiny real `stp bc` in this process (random:vit_tiny_patch16 on two drawer-open demos of 8 steps at
32 px, collected into a temporary folder unless --demos names a folder with drawer-open/ in it; 2 epochs,
2 evaluation episodes, rollouts in this process) under `sys.setprofile`. Followed: `run_bc`'s config
object from the call of `eval.bc.run_bc`, and the protocol that `eval.bc.load_protocol` returns to it.
Every Python call receiving one of them as an argument (self included) is one step of its trip, in call
order; a step into a module other than the previous step's, that the object visited before, is a return
(A -> B -> A: one return to A). Two variants beside: "carried" also counts a call receiving an object that
holds it as an attribute, two levels deep (`run.config` of a BCRun, `training.run.config`); "config fields"
counts a call receiving one of the config's str / path / container field values, by identity (where the
config's settings go). Also printed: the nested returns (A calls B, which calls back into A with
the object, on one call stack) and the chains (the calls holding the object on the stack) of the returns.
Only the project's modules (stp, eval, maskvit) count, unless --all-modules (stdlib and libraries too).
"""

from __future__ import annotations

import argparse
import inspect
import sys
import tempfile
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

GOAL = 6  # issue 27: the config's trip returns to a module it had left at most 6 times
PROJECT = ("stp", "eval", "maskvit")
TASK = "drawer-open"
TINY = {"image_size": 32, "encoder_image_size": 32, "episodes": 2, "horizon": 8, "bc_epochs": 2, "bc_eval_every": 1,
        "num_demos": 2}


@dataclass
class Trip:
    """One followed object: its steps (module, function, chain) in call order and the calls holding it now."""

    label: str
    obj: object
    carried: bool = False  # also an argument that holds obj as an attribute (two levels deep)
    targets: list[object] = field(default_factory=list)  # matched by identity (default: [obj])
    steps: list[tuple[str, str, tuple[str, ...]]] = field(default_factory=list)
    nested: Counter = field(default_factory=Counter)  # module -> returns along one call stack
    active: list[tuple[object, str, str]] = field(default_factory=list)  # (frame, module, function)

    def __post_init__(self):
        self.targets = self.targets or [self.obj]

    def received(self, values: list[object]) -> bool:
        return any(any(value is t for t in self.targets) or self.carried and holds(value, self.obj, 2) for value in values)

    def enter(self, frame, module: str, function: str) -> None:
        chain = tuple(f"{m}.{f}" for _, m, f in self.active)
        above = [m for _, m, _ in self.active]
        if above and module != above[-1] and module in above:
            self.nested[module] += 1
        self.steps.append((module, function, chain))
        self.active.append((frame, module, function))

    def returns(self) -> list[tuple[int, str]]:
        """(step index, module) of every step into a module left before."""
        seen, found = set(), []
        for i, (module, _, _) in enumerate(self.steps):
            if i and module != self.steps[i - 1][0] and module in seen:
                found.append((i, module))
            seen.add(module)
        return found


class Tracer:
    """The `sys.setprofile` function: starts following at run_bc's call, the protocol at load_protocol's return."""

    def __init__(self, all_modules: bool):
        import eval.bc

        self.all_modules = all_modules
        self.run_bc, self.load_protocol = eval.bc.run_bc.__code__, eval.bc.load_protocol.__code__
        self.trips: list[Trip] = []
        self.resumable: dict[int, object] = {}  # generator frames already entered (a resume is no new step)

    def counted(self, module: str) -> bool:
        return self.all_modules or module.split(".")[0] in PROJECT

    def __call__(self, frame, event: str, arg) -> None:
        if event == "call":
            self.on_call(frame)
        elif event == "return":
            for trip in self.trips:
                if trip.active and trip.active[-1][0] is frame:
                    trip.active.pop()
            if frame.f_code is self.load_protocol and len(self.trips) == 3:
                self.trips += [Trip("protocol", arg), Trip("protocol, carried", arg, carried=True)]

    def on_call(self, frame) -> None:
        code = frame.f_code
        if code is self.run_bc and not self.trips:
            config = frame.f_locals["config"]
            fields = [v for v in vars(config).values() if isinstance(v, (str, Path, tuple, list, dict)) and v not in ("", (), [], {})]
            self.trips += [Trip("config", config), Trip("config, carried", config, carried=True),
                           Trip("config fields", config, targets=fields)]
        module = frame.f_globals.get("__name__", "?")
        takes = code.co_argcount + code.co_kwonlyargcount or code.co_flags & (inspect.CO_VARARGS | inspect.CO_VARKEYWORDS)
        if not self.trips or not takes or not self.counted(module):
            return
        received = arguments(frame)
        resumed = id(frame) in self.resumable
        function = code.co_qualname
        if function.startswith("__create_fn__"):  # a dataclass-generated method: name it by its class
            function = f"{type(frame.f_locals.get('self')).__qualname__}.{code.co_name}"
        for trip in self.trips:
            if trip.received(received):
                if resumed:  # a generator resumed: back on the stack, not a new step
                    trip.active.append((frame, module, function))
                    continue
                trip.enter(frame, module, function)
                if code.co_flags & (inspect.CO_GENERATOR | inspect.CO_COROUTINE | inspect.CO_ASYNC_GENERATOR):
                    self.resumable[id(frame)] = frame


def arguments(frame) -> list[object]:
    """The values a call received (positional, keyword-only, *args items, **kwargs values)."""
    code, local = frame.f_code, frame.f_locals
    count = code.co_argcount + code.co_kwonlyargcount
    values = [local.get(name) for name in code.co_varnames[:count]]
    if code.co_flags & inspect.CO_VARARGS:
        values += list(local.get(code.co_varnames[count], ()))
        count += 1
    if code.co_flags & inspect.CO_VARKEYWORDS:
        values += list(local.get(code.co_varnames[count], {}).values())
    return values


def holds(value: object, obj: object, depth: int) -> bool:
    """Whether `obj` is one of value's attributes (or theirs, `depth` levels down)."""
    attributes = getattr(value, "__dict__", None)
    if depth == 0 or not isinstance(attributes, dict):
        return False
    return any(a is obj or holds(a, obj, depth - 1) for a in list(attributes.values()))


def tiny_demos(folder: Path) -> Path:
    """Two drawer-open expert episodes (32 px, 8 steps) in folder/drawer-open (the `stp demos` layout)."""
    from eval.collect import collect_demos

    collect_demos("metaworld", TASK, folder / TASK, num_episodes=2, image_size=32, horizon=8, keep_failed=True,
                  progress=False)
    return folder


def run_traced(demos: Path, work: Path, all_modules: bool) -> Tracer:
    """`stp bc` at tiny size through the CLI, traced."""
    from stp.cli import main

    argv = ["bc", "--encoder", "random:vit_tiny_patch16", "--demos", str(demos), "--task", TASK, "--out", str(work / "run"),
            "--seed", "100", "--workers", "0", "--no-progress", f"cache_dir={work / 'cache'}"]
    for key, value in TINY.items():
        argv += ["--set", f"{key}={value}"]
    tracer = Tracer(all_modules)
    sys.setprofile(tracer)
    try:
        status = main(argv)
    finally:
        sys.setprofile(None)
    if status:
        raise SystemExit(f"stp bc failed (status {status})")
    return tracer


def report(trip: Trip, goal: int | None) -> None:
    returns = trip.returns()
    modules = Counter(module for module, _, _ in trip.steps)
    per_module = Counter(module for _, module in returns)
    print(f"{trip.label} ({type(trip.obj).__name__}): {len(trip.steps)} calls in {len(modules)} modules, "
          f"{len(returns)} returns to a module it had left")
    print("  calls per module:   " + ", ".join(f"{m} {n}" for m, n in modules.most_common()))
    print("  returns per module: " + (", ".join(f"{m} {n}" for m, n in per_module.most_common()) or "none"))
    print(f"  nested returns (back into a module up the same call stack): {sum(trip.nested.values())}"
          + "".join(f", {m} {n}" for m, n in trip.nested.most_common()))
    if goal is not None:
        print(f"  goal <= {goal}: {'met' if len(returns) <= goal else 'NOT met'}")
    chains = Counter()
    for i, _ in returns:
        before, (module, function, chain) = trip.steps[i - 1], trip.steps[i]
        chains[(" > ".join(chain) or "(top)", f"{before[0]}.{before[1]} -> {module}.{function}")] += 1
    for (chain, step), count in chains.most_common(10):
        print(f"  {count}x  {step}\n        on the stack: {chain}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", type=Path, help=f"a demos root with {TASK}/ in it (default: collect tiny ones)")
    parser.add_argument("--all-modules", action="store_true", help="count stdlib and library modules too")
    args = parser.parse_args()
    from stp.env import setup_environment

    setup_environment()
    with tempfile.TemporaryDirectory(prefix="config_trips-") as tmp:
        work = Path(tmp)
        demos = args.demos or tiny_demos(work / "demos")
        tracer = run_traced(demos, work, args.all_modules)
    for trip in tracer.trips:
        report(trip, GOAL if trip.label.startswith("config") else None)
    print("total returns: " + ", ".join(f"{t.label} {len(t.returns())}" for t in tracer.trips) + f" (goal for config <= {GOAL})")


if __name__ == "__main__":
    main()
