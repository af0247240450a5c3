"""Typed configs: dataclasses filled from YAML files in configs/ plus dotted command-line overrides.

Every experiment is a config plus overrides. Loading is strict: an unknown key, a wrong type or
a missing required field stops the run at start with a message naming the file and the key.

    cfg = load_config(PretrainConfig, "pretrain/cpu_stp", ["optim.base_lr=3e-4", "model.name=mae_vit_tiny_patch16"])

A YAML file may start with `_base_: other.yaml` (relative to itself) to inherit and override.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.resources
import inspect
import json
import re
import sys
import types
import typing
from pathlib import Path
from typing import Any, Sequence, TypeVar

import dacite
import yaml

from stp.errors import ConfigError, did_you_mean

T = TypeVar("T")



def config_root() -> Path:
    """The shipped configs: the repository's configs/ in a source checkout (stp/ beside pyproject.toml),
    else the installed package data `stp.configs` (pyproject.toml maps configs/ into the wheel there)."""
    checkout = Path(__file__).resolve().parents[1]
    if (checkout / "pyproject.toml").is_file() and (checkout / "configs").is_dir():
        return checkout / "configs"
    return Path(str(importlib.resources.files("stp.configs")))


CONFIG_ROOT = config_root()


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads `1e-3` and `3E+4` as floats (YAML 1.1 wants a dot: `1.0e-3`)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*\.[0-9_]*(?:[eE][-+]?[0-9]+)?|[0-9][0-9_]*[eE][-+]?[0-9]+|\.[0-9_]+(?:[eE][-+]?[0-9]+)?"
               r"|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$"),
    list("-+0123456789."),
)


def parse_yaml(text: str) -> Any:
    return yaml.load(text, Loader=_Loader)


def resolve_config_path(name: str | Path) -> Path:
    """Turn `pretrain/cpu_stp` or a file path into an existing YAML path."""
    path = Path(name)
    candidates = [path, path.with_suffix(".yaml"), CONFIG_ROOT / path, (CONFIG_ROOT / path).with_suffix(".yaml")]
    for candidate in candidates:
        if candidate.is_file():
            return candidate.resolve()
    raise ConfigError(f"config {str(name)!r} not found (looked for a file, and under {CONFIG_ROOT})")


def read_yaml(path: Path, _chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """Read one YAML mapping, following `_base_` inheritance (a missing or cyclic base is a ConfigError)."""
    try:
        data = parse_yaml(path.read_text()) or {}
    except yaml.YAMLError as error:
        raise ConfigError(f"{path}: not valid YAML: {error}") from None
    except (OSError, UnicodeDecodeError) as error:
        raise ConfigError(f"{path}: cannot read it ({error})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    base = data.pop("_base_", None)
    if base is not None:
        parent = (path.parent / str(base)).resolve()
        if not parent.is_file():
            raise ConfigError(f"{path}: _base_ {base!r} not found (looked for {parent})")
        if parent in (*_chain, path.resolve()):
            cycle = " -> ".join(str(p) for p in (*_chain, path.resolve(), parent))
            raise ConfigError(f"{path}: _base_ {base!r} makes a cycle: {cycle}")
        data = deep_merge(read_yaml(parent, (*_chain, path.resolve())), data)
    return data


def deep_merge(base: dict[str, Any], update: dict[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = deep_merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def apply_overrides(data: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Apply `a.b.c=value` strings; values are parsed as YAML scalars/lists (`3`, `1e-3`, `[1, 2]`, `null`)."""
    data = dict(data)
    for override in overrides:
        key, sep, raw = override.partition("=")
        if not sep or not key:
            raise ConfigError(f"override {override!r} is not of the form key.path=value")
        try:
            value = parse_yaml(raw) if raw != "" else ""
        except yaml.YAMLError:
            value = raw
        node = data
        parts = key.strip().split(".")
        for part in parts[:-1]:
            child = node.get(part)
            child = dict(child) if isinstance(child, dict) else {}
            node[part] = child
            node = child
        node[parts[-1]] = value
    return data


def _alternatives(hint: Any) -> list[Any]:
    """The members of a union (`X | None` -> [X, NoneType]), else the hint itself."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return [member for arg in typing.get_args(hint) for member in _alternatives(arg)]
    return [hint]


def unknown_keys(cls: type, data: Any, prefix: str = "") -> list[str]:
    """Dotted paths of keys in `data` that are not fields of dataclass `cls` (recursing into nested
    dataclasses, lists/tuples of them and dicts whose values are dataclasses)."""
    if not (dataclasses.is_dataclass(cls) and isinstance(data, dict)):
        return []
    hints = typing.get_type_hints(cls)
    fields = {f.name for f in dataclasses.fields(cls)}
    found = [f"{prefix}{key}" for key in data if key not in fields]
    for key, value in data.items():
        if key not in fields:
            continue
        for hint in _alternatives(hints[key]):
            origin, args = typing.get_origin(hint), typing.get_args(hint)
            if dataclasses.is_dataclass(hint):
                found += unknown_keys(hint, value, f"{prefix}{key}.")
            elif origin in (list, tuple) and isinstance(value, (list, tuple)) and args and dataclasses.is_dataclass(args[0]):
                for index, item in enumerate(value):
                    found += unknown_keys(args[0], item, f"{prefix}{key}[{index}].")
            elif origin is dict and isinstance(value, dict) and len(args) == 2 and dataclasses.is_dataclass(args[1]):
                for name, item in value.items():
                    found += unknown_keys(args[1], item, f"{prefix}{key}.{name}.")
    return found


def key_paths(cls: type, prefix: str = "") -> list[str]:
    """Every dotted key of dataclass `cls`, nested dataclasses included (`data.image_size`)."""
    hints = typing.get_type_hints(cls)
    paths = []
    for f in dataclasses.fields(cls):
        paths.append(prefix + f.name)
        nested = [h for h in _alternatives(hints[f.name]) if dataclasses.is_dataclass(h)]
        if nested:
            paths += key_paths(nested[0], f"{prefix}{f.name}.")
    return paths


def from_dict(cls: type[T], data: dict[str, Any], source: str = "config") -> T:
    """Build a dataclass strictly (unknown keys and wrong types are errors naming the key)."""
    unknown = unknown_keys(cls, data)
    if unknown:
        known = key_paths(cls)
        named = ", ".join(f"{key}{did_you_mean(key, known)}" for key in unknown)
        raise ConfigError(f"{source}: unknown key(s) {named} for {cls.__name__}")
    try:
        return dacite.from_dict(cls, data, config=dacite.Config(strict=True, cast=[tuple, Path]))
    except dacite.UnexpectedDataError as error:
        keys = ", ".join(sorted(error.keys))
        raise ConfigError(f"{source}: unknown key(s) {keys} for {cls.__name__}") from None
    except dacite.WrongTypeError as error:
        raise ConfigError(
            f"{source}: key {error.field_path!r} has value {error.value!r} of type "
            f"{type(error.value).__name__}, expected {getattr(error.field_type, '__name__', error.field_type)}"
        ) from None
    except dacite.MissingValueError as error:
        raise ConfigError(f"{source}: required key {error.field_path!r} is missing for {cls.__name__}") from None
    except dacite.DaciteError as error:
        raise ConfigError(f"{source}: {error}") from None


def load_config(cls: type[T], name: str | Path | None = None, overrides: Sequence[str] = ()) -> T:
    """Load `cls` from a YAML config (name under configs/ or a path) and apply overrides."""
    data: dict[str, Any] = {}
    source = "defaults"
    if name is not None:
        path = resolve_config_path(name)
        data = read_yaml(path)
        source = str(path)
    aliases = getattr(cls, "KEY_ALIASES", {})
    data = {aliases.get(key, key): value for key, value in data.items()}
    if overrides:
        data = apply_overrides(data, [_unalias(o, aliases) for o in overrides])
        source += " + overrides"
    config = from_dict(cls, data, source)
    validate = getattr(config, "validate", None)
    if callable(validate):
        try:
            validate()
        except ValueError as error:
            raise ConfigError(f"{source}: {error}") from None
    return config


def _unalias(override: str, aliases: dict[str, str]) -> str:
    """`out=x` -> `run_dir=x` for a config whose KEY_ALIASES maps the shared name `out` to its own key."""
    key, sep, rest = override.partition("=")
    head, dot, tail = key.strip().partition(".")
    return f"{aliases.get(head, head)}{dot}{tail}{sep}{rest}" if sep else override


def to_dict(config: Any) -> dict[str, Any]:
    """A JSON/YAML-ready dict of a config dataclass (tuples become lists, paths strings)."""
    return json.loads(json.dumps(dataclasses.asdict(config), default=str))


def save_config(config: Any, path: str | Path) -> None:
    Path(path).write_text(yaml.safe_dump(to_dict(config), sort_keys=False))


# --------------------------------------------------------------------------------------------
# The command-line convention of every job: --config NAME + key=value overrides; flags are shortcuts
# --------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Shortcut:
    """A flag that stands for one config key: `--task a --task b` is `tasks=[a, b]` (action "append"),
    `--frames 0 60` is `frames=[0, 60]` ("list"), `--keep-failed` is `keep_failed=true` ("true"),
    `--no-progress` is `progress=false` ("false"). Several flags may stand for one key (`--out` and
    the older `--run-dir`)."""

    flag: str
    key: str
    help: str = ""
    action: str = "value"  # value | append | list | true | false
    type: type = str
    metavar: str | None = None  # default: the key's last part in capitals (`--task TASK`)


def _type_name(hint: Any) -> str:
    if isinstance(hint, type) and not typing.get_args(hint):
        return hint.__name__
    return re.sub(r"\b(?:\w+\.)+(\w+)", r"\1", str(hint)).replace("NoneType", "None")  # stp.data.X -> X


def field_docs(cls: type) -> dict[str, str]:
    """One line per field: the comment on the field's line of the dataclass source (`x: int = 1  # what`)."""
    try:
        source = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    return {m[1]: m[2].strip() for m in re.finditer(r"^\s+(\w+)\s*:[^\n#]*?\s#\s*(.+)$", source, re.M)}


def config_keys(cls: type, instance: Any = None, prefix: str = "") -> list[tuple[str, str, Any, str]]:
    """(dotted key, type, value in `instance` or the default, description) for every key of `cls`."""
    hints, docs = typing.get_type_hints(cls), field_docs(cls)
    rows = []
    for f in dataclasses.fields(cls):
        value = getattr(instance, f.name) if instance is not None else (
            f.default if f.default is not dataclasses.MISSING else
            f.default_factory() if f.default_factory is not dataclasses.MISSING else dataclasses.MISSING)
        nested = [h for h in _alternatives(hints[f.name]) if dataclasses.is_dataclass(h)]
        if nested and dataclasses.is_dataclass(value):
            rows += config_keys(nested[0], value, f"{prefix}{f.name}.")
        else:
            rows.append((prefix + f.name, _type_name(hints[f.name]), value, docs.get(f.name, "")))
    return rows


def _shown(value: Any, width: int = 28) -> str:
    if value is dataclasses.MISSING:
        return "(required)"
    text = json.dumps(value, default=str) if not dataclasses.is_dataclass(value) else json.dumps(to_dict(value))
    return text if len(text) <= width else text[: width - 3] + "..."


def _flatten(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat = {}
    for key, value in data.items():
        if isinstance(value, dict) and value:
            flat.update(_flatten(value, f"{prefix}{key}."))
        flat[f"{prefix}{key}"] = value
    return flat


def config_help(cls: type, default: str | None) -> str:
    """The config keys of a command: key, type, value in the default config, description (for --help)."""
    instance, origin, given = None, "defaults", {}
    if default is not None:
        try:
            instance, origin = load_config(cls, default), f"configs/{default}.yaml"
        except ConfigError:  # a config with required keys left to the command line: show what its YAML sets
            with contextlib.suppress(ConfigError):
                given, origin = _flatten(read_yaml(resolve_config_path(default))), f"configs/{default}.yaml"
    rows = [(key, t, given.get(key, value), doc) for key, t, value, doc in config_keys(cls, instance)]
    width = max(len(key) for key, *_ in rows)
    kind = max(len(t) for _, t, *_ in rows)
    lines = [f"config keys (key=value overrides; values of {origin}):"]
    for key, type_name, value, doc in rows:
        lines.append(f"  {key:<{width}}  {type_name:<{kind}}  {_shown(value):<28}  {doc}".rstrip())
    aliases = getattr(cls, "KEY_ALIASES", {})
    if aliases:
        lines.append("aliases: " + ", ".join(f"{a} = {k}" for a, k in aliases.items()))
    return "\n".join(lines)


def add_config_arguments(parser: Any, default: str | None, shortcuts: Sequence[Shortcut] = (), example: str = "",
                         cls: type | None = None) -> None:
    """`--config` (a YAML under configs/ or a path), `--print-config`, the shortcut flags and trailing
    `key=value` overrides; with `cls`, --help lists its keys with types, defaults and descriptions."""
    parser.add_argument("--config", default=default, metavar="NAME|PATH",
                        help=f"config under configs/ or a YAML path (default {default})")
    parser.add_argument("--print-config", action="store_true", help="print the resolved config (YAML) and exit")
    for s in shortcuts:
        dest = f"shortcut:{s.key}"
        metavar = s.metavar or s.key.split(".")[-1].upper()
        if s.action in ("true", "false"):
            parser.add_argument(s.flag, dest=dest, action="store_const", const=s.action == "true", default=None,
                                help=f"{s.help} (= {s.key}={s.action})")
        elif s.action == "list":
            parser.add_argument(s.flag, dest=dest, type=s.type, nargs="+", default=None, metavar=metavar,
                                help=f"{s.help} (= {s.key}=[...])")
        else:
            parser.add_argument(s.flag, dest=dest, type=s.type, default=[] if s.action == "append" else None,
                                action="append" if s.action == "append" else "store", metavar=metavar,
                                help=f"{s.help} (= {s.key}=[...], repeatable)" if s.action == "append" else f"{s.help} (= {s.key}=...)")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help=f"config overrides{', e.g. ' + example if example else ''}")
    parser.set_defaults(config_shortcuts=tuple(shortcuts))
    if cls is not None:
        parser.epilog = config_help(cls, default)


def _yaml_value(value: Any) -> str:
    return json.dumps(value) if isinstance(value, (str, list, bool)) else str(value)


def overrides_from_args(args: Any) -> list[str]:
    """The shortcut flags given as overrides, then the explicit `key=value` ones (which win)."""
    found = []
    for key in dict.fromkeys(s.key for s in getattr(args, "config_shortcuts", ())):  # flags sharing a key share its dest
        value = getattr(args, f"shortcut:{key}")
        if value is None or value == []:
            continue
        found.append(f"{key}={_yaml_value(value)}")
    return [*found, *args.overrides]


def config_from_args(cls: type[T], args: Any, extra: Sequence[str] = (), adjust: Any = None) -> T:
    """`cls` from `--config`, `extra` overrides (a command's own), the shortcut flags and `key=value` overrides,
    then `adjust(cfg)` (a command's own flags). With `--print-config`: print it as YAML and exit."""
    cfg = load_config(cls, args.config, [*extra, *overrides_from_args(args)])
    if adjust is not None:
        adjust(cfg)
    if getattr(args, "print_config", False):
        sys.stdout.write(yaml.safe_dump(to_dict(cfg), sort_keys=False))
        raise SystemExit(0)
    return cfg
