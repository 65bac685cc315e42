"""Configuration machinery: nested dataclasses as the single source of defaults, choices and help.

A config is a dataclass whose fields carry a type (``Literal[...]`` for a choice list, ``X | None``
for optional values), a default, optionally an inclusive range (:func:`bounded`), and a docstring
(the string literal under the field, read back by :func:`field_docs`). Fields whose type is itself
a config dataclass nest. From that one declaration this module derives

- strict construction from nested dicts (:func:`from_dict`: unknown keys, wrong types, values off
  a choice list or out of range are a :class:`Fire3DError` naming the dotted field);
- the full resolved configuration as JSON-ready dicts (:func:`to_dict`);
- a flat schema by dotted path (:func:`schema`) for other front ends (Blender's preferences);
- command-line flags for every field (:func:`add_arguments` / :func:`overrides_from_arguments`).

The concrete job configuration is :class:`backend.config.ReconstructConfig`.
"""

import argparse
import ast
import dataclasses
import functools
import inspect
import json
import math
import textwrap
import types
import typing
from dataclasses import field
from pathlib import Path
from typing import Any, Literal

from backend.errors import Fire3DError


def bounded(default, low=None, high=None, **kwargs):
    """A dataclass field with an inclusive allowed range, checked by :func:`from_dict`."""
    return field(default=default, metadata={"range": (low, high)}, **kwargs)


def parse_size(text: str) -> tuple[int, int] | int:
    """``WIDTH`` or ``WIDTHxHEIGHT`` (the ``--resize`` syntax) as an int or a (width, height) pair."""
    try:
        if "x" in text.lower():
            w, h = text.lower().split("x")
            return int(w), int(h)
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--resize takes WIDTH or WIDTHxHEIGHT, got {text!r}") from None


# --- reflection -----------------------------------------------------------------------------------

@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of a dataclass (the string literal after its annotation)."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):
        return {}
    docs: dict[str, str] = {}
    body = tree.body[0].body
    for node, after in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant) and isinstance(after.value.value, str)):
            docs[node.target.id] = " ".join(after.value.value.split())
    return docs


@functools.cache
def hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def is_config(tp) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _members(tp) -> list:
    """The members of a union (``X | None`` gives ``[X, NoneType]``), or ``[tp]``."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return list(typing.get_args(tp))
    return [tp]


def choices_of(tp) -> list | None:
    """The allowed values of a ``Literal`` field (``None`` included when optional); None otherwise."""
    out = []
    for member in _members(tp):
        if typing.get_origin(member) is Literal:
            out += list(typing.get_args(member))
        elif member is type(None):
            out.append(None)
        else:
            return None
    return out


def type_name(tp) -> str:
    names = []
    for member in _members(tp):
        if member is type(None):
            names.append("none")
        elif typing.get_origin(member) is Literal:
            names.append(" | ".join(repr(a) for a in typing.get_args(member)))
        elif typing.get_origin(member) is tuple:
            names.append("[" + ", ".join(a.__name__ for a in typing.get_args(member)) + "]")
        else:
            names.append(getattr(member, "__name__", str(member)))
    return " or ".join(names)


def coerce(value, tp, where: str):
    """``value`` (JSON-like) as a value of annotation ``tp``, or a Fire3DError saying what is wrong."""
    for member in _members(tp):
        if member is type(None):
            if value is None:
                return None
        elif typing.get_origin(member) is Literal:
            for allowed in typing.get_args(member):
                if value == allowed and type(value) is type(allowed):
                    return value
        elif typing.get_origin(member) is tuple:
            args = typing.get_args(member)
            if isinstance(value, (list, tuple)) and len(value) == len(args):
                try:
                    return tuple(coerce(v, a, where) for v, a in zip(value, args))
                except Fire3DError:
                    continue
        elif member is bool:
            if isinstance(value, bool):
                return value
        elif member is int:
            if isinstance(value, int) and not isinstance(value, bool):
                return value
        elif member is float:
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                if not math.isfinite(value):
                    raise Fire3DError(f"{where} must be a finite number, got {value}.")
                return float(value)
        elif member is str:
            if isinstance(value, str):
                return value
    choices = choices_of(tp)
    shown = repr(value) if len(repr(value)) <= 60 else repr(value)[:57] + "..."
    if choices is not None:
        allowed = "one of " + ", ".join("none" if c is None else repr(c) for c in choices)
    else:
        allowed = type_name(tp)
    raise Fire3DError(f"{where} cannot be {shown}: use {allowed}.")


def check_range(value, f: dataclasses.Field, where: str) -> None:
    low, high = f.metadata.get("range", (None, None))
    if value is None or isinstance(value, (str, bool)):
        return
    for v in (value if isinstance(value, tuple) else (value,)):
        if (low is not None and v < low) or (high is not None and v > high):
            span = (f"at least {low}" if high is None else f"at most {high}" if low is None
                    else f"between {low} and {high}")
            raise Fire3DError(f"{where} is {v}, but it must be {span}.")


# --- dicts --------------------------------------------------------------------------------------------

def to_dict(config) -> dict:
    """The full configuration as nested JSON-ready dicts (tuples become lists)."""
    out = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            out[f.name] = to_dict(value)
        else:
            out[f.name] = list(value) if isinstance(value, tuple) else value
    return out


def from_dict(cls: type, overrides: dict | None = None, prefix: str = ""):
    """A ``cls`` with the nested ``overrides`` applied over its defaults, every value checked."""
    if overrides is None:
        overrides = {}
    if not isinstance(overrides, dict):
        raise Fire3DError(f"option {prefix.rstrip('.') or 'options'} must be an object of settings "
                          f"(a JSON dict), not {type(overrides).__name__}.")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = [str(k) for k in overrides if k not in fields]
    if unknown:
        shown = ", ".join(prefix + k[:40] for k in unknown[:5])
        raise Fire3DError(f"unknown option(s) {shown}; the known ones here are "
                          f"{', '.join(prefix + k for k in fields)} (python -m backend config --schema lists all).")
    values = {}
    for name, f in fields.items():
        path = prefix + name
        tp = hints(cls)[name]
        if is_config(tp):
            values[name] = from_dict(tp, overrides.get(name), f"{path}.")
        elif name in overrides:
            value = coerce(overrides[name], tp, f"option {path}")
            check_range(value, f, f"option {path}")
            values[name] = value
    return cls(**values)


def merge(base: dict, overrides: dict) -> dict:
    """Nested dicts: ``overrides`` applied over ``base`` (neither is changed)."""
    out = dict(base)
    for key, value in overrides.items():
        out[key] = merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def schema(cls: type, prefix: str = "") -> dict[str, dict]:
    """Every leaf field by dotted path: default, type, choices, range and help (JSON-ready)."""
    out: dict[str, dict] = {}
    docs = field_docs(cls)
    defaults = cls()
    for f in dataclasses.fields(cls):
        path = f"{prefix}{f.name}"
        tp = hints(cls)[f.name]
        if is_config(tp):
            out.update(schema(tp, f"{path}."))
            continue
        default = getattr(defaults, f.name)
        entry = {"default": list(default) if isinstance(default, tuple) else default,
                 "type": type_name(tp), "help": docs.get(f.name, "")}
        choices = choices_of(tp)
        if choices is not None:
            entry["choices"] = choices
        low, high = f.metadata.get("range", (None, None))
        if low is not None:
            entry["min"] = low
        if high is not None:
            entry["max"] = high
        out[path] = entry
    return out


def field_at(cls: type, path: str) -> tuple[dataclasses.Field, Any]:
    """The dataclass field at a dotted path and its type annotation."""
    *sections, name = path.split(".")
    for s in sections:
        cls = hints(cls)[s]
    return next(f for f in dataclasses.fields(cls) if f.name == name), hints(cls)[name]


def read_json_file(path: str | Path) -> dict:
    """A JSON object of settings from a file, or a Fire3DError naming the file and the fix."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise Fire3DError(f"the config file {path} does not exist: give the path of a JSON file of settings.") \
            from None
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise Fire3DError(f"the config file {path} is not readable JSON ({str(exc)[:80]}): fix it, or start "
                          "from python -m backend config > FILE.json.") from None
    if not isinstance(data, dict):
        raise Fire3DError(f"the config file {path} holds a {type(data).__name__}, not an object of settings.")
    return data


# --- the command line ---------------------------------------------------------------------------------

def _flag(path: str) -> str:
    return "--" + path.replace("_", "-")


def _argument_type(tp, where: str):
    """An argparse ``type=`` callable turning one command-line word into a checked value."""
    members = _members(tp)

    def convert(text: str):
        if text.lower() == "none" and type(None) in members:
            return None
        if any(typing.get_origin(m) is tuple for m in members):
            return coerce(parse_size(text), tp, where)
        numeric = [m for m in members if m in (int, float) or (
            typing.get_origin(m) is Literal and all(isinstance(a, (int, float)) for a in typing.get_args(m)))]
        for m in numeric:
            try:
                number = float(text) if m is float else int(text)
            except ValueError:
                continue
            return coerce(number, tp, where)
        return coerce(text, tp, where)

    def argparse_convert(text: str):
        try:
            return convert(text)
        except Fire3DError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    argparse_convert.__name__ = type_name(tp)
    return argparse_convert


def _metavar(tp, choices) -> str:
    if choices:
        return "{" + ",".join("none" if c is None else str(c) for c in choices) + "}"
    members = [m for m in _members(tp) if m is not type(None)]
    if any(typing.get_origin(m) is tuple for m in members):
        return "W|WxH"
    return {int: "N", float: "X", str: "TEXT"}.get(members[0], "VALUE") if members else "VALUE"


def add_arguments(parser: argparse.ArgumentParser, root: type, sections: tuple[str, ...] | None = None,
                  aliases: dict[str, str] | None = None, top_level: bool = True) -> None:
    """A flag for every field of ``root`` (dotted: ``--meshing.max-faces``), all defaulting to None.

    ``sections``: which nested configs get flags (None: all); ``top_level``: whether the root's own
    plain fields do. ``aliases`` maps short flag names (``max-faces``) to dotted paths.
    """
    docs = field_docs(root)
    parser.add_argument("--config", metavar="FILE.json", dest="config_file",
                        help="JSON file of settings, nested as in scene.json's \"config\" (flags override it)")
    by_path: dict[str, list[str]] = {}
    for alias, path in (aliases or {}).items():
        by_path.setdefault(path, []).append(alias)
    groups: dict[str, argparse._ArgumentGroup] = {}
    for path, entry in schema(root).items():
        section = path.split(".")[0] if "." in path else ""
        if (section and sections is not None and section not in sections) or (not section and not top_level):
            continue
        if section not in groups:
            groups[section] = parser.add_argument_group(f"{section} settings" if section else "job settings",
                                                        docs.get(section) if section else None)
        f, tp = field_at(root, path)
        flags = [_flag(path)] + [f"--{a}" for a in by_path.get(path, [])]
        help_text = f"{entry['help']} (default: {entry['default']})".replace("%", "%%")
        if tp is bool:
            groups[section].add_argument(*flags, dest=path, default=None, action=argparse.BooleanOptionalAction,
                                         help=help_text)
        else:
            groups[section].add_argument(*flags, dest=path, default=None, type=_argument_type(tp, _flag(path)),
                                         metavar=_metavar(tp, entry.get("choices")), help=help_text)


def expand_aliases(overrides: dict, aliases: dict[str, str]) -> dict:
    """Top-level alias keys of a settings dict (``max_faces`` or ``max-faces``) moved to their dotted path."""
    out: dict = {}
    for key, value in overrides.items():
        path = aliases.get(key.replace("_", "-")) if isinstance(key, str) else None
        if path is None:
            out = merge(out, {key: value})
            continue
        node: dict = {}
        *sections, name = path.split(".")
        leaf = node
        for s in sections:
            leaf = leaf.setdefault(s, {})
        leaf[name] = value
        if sections and not isinstance(out.get(sections[0], {}), dict):
            raise Fire3DError(f"option {sections[0]} must be an object of settings, got {out[sections[0]]!r}.")
        out = merge(out, node)
    return out


def overrides_from_arguments(args: argparse.Namespace, root: type, aliases: dict[str, str] | None = None) -> dict:
    """The nested dict of settings given on the command line: the ``--config`` file, flags over it."""
    given: dict = {}
    for path in schema(root):
        value = getattr(args, path, None)
        if value is None:
            continue
        node = given
        *sections, name = path.split(".")
        for s in sections:
            node = node.setdefault(s, {})
        node[name] = list(value) if isinstance(value, tuple) else value
    from_file = read_json_file(args.config_file) if getattr(args, "config_file", None) else {}
    return merge(expand_aliases(from_file, aliases or {}), given)
