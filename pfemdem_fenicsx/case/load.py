"""Case files: TOML read into the typed, validated dataclasses of ``case_schema``.

Every problem in a file is reported at once, each naming the file and the key: unknown keys
(with the nearest valid one), missing keys, wrong types and non-physical values. Nothing is
clamped or guessed. ``--set section.key=value`` overrides apply before validation, so an
override is checked like the file itself.
"""

from __future__ import annotations

import difflib
import math
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import MISSING, fields
from pathlib import Path
from typing import Any

from pfemdem_fenicsx.case.grains import MOVED
from pfemdem_fenicsx.case.schema import LIST_SECTIONS, SECTIONS, Case


class CaseError(ValueError):
    """A case file (or its overrides) is invalid; ``problems`` lists every reason."""

    def __init__(self, source: str, problems: Sequence[str]):
        self.source = source
        self.problems = list(problems)
        lines = "\n".join(f"  - {p}" for p in self.problems)
        super().__init__(f"{source}: {len(self.problems)} problem(s) in the case:\n{lines}")


def _convert(value: Any, hint: Any) -> Any:
    """Convert a TOML value to ``hint``; raise TypeError with a readable message."""
    origin = typing.get_origin(hint)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise TypeError(f"must be a number, got {type(value).__name__} {value!r}")
        if not math.isfinite(value):
            raise TypeError(f"must be finite, got {value}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise TypeError(f"must be an integer, got {type(value).__name__} {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise TypeError(f"must be true or false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise TypeError(f"must be a string, got {type(value).__name__} {value!r}")
        return value
    if origin is list:
        (item,) = typing.get_args(hint)
        if not isinstance(value, list):
            raise TypeError(f"must be a list, got {type(value).__name__} {value!r}")
        return [_convert(v, item) for v in value]
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in typing.get_args(hint):
            return None  # TOML has no null: only a case built from a dict (asdict) has it
        for arg in typing.get_args(hint):
            try:
                return _convert(value, arg)
            except TypeError:
                pass
        raise TypeError(f"has the wrong type: {value!r}")
    raise TypeError(f"unsupported field type {hint}")  # pragma: no cover


def _suggest(key: str, known, pattern: str) -> str:
    """' (did you mean ...?)' with the nearest known name, or ''."""
    near = difflib.get_close_matches(key, known, n=1)
    return f" (did you mean {pattern.format(near[0])}?)" if near else ""


def _build_section(cls: type, name: str, raw: Any, problems: list[str]):
    if not isinstance(raw, Mapping):
        problems.append(f"[{name}]: must be a table, got {type(raw).__name__}")
        return None
    hints = typing.get_type_hints(cls)
    known = {f.name: f for f in fields(cls)}
    for key in raw:
        if name == "grains" and key in MOVED:
            problems.append(f"grains.{key}: this key is now {MOVED[key]} (its own section)")
        elif key not in known:
            problems.append(f"{name}.{key}: unknown key{_suggest(key, known, name + '.{}')}")
    values = {}
    ok = True
    for key, f in known.items():
        if key not in raw:
            if f.default is MISSING and f.default_factory is MISSING:
                problems.append(f"{name}.{key}: missing (required: {f.metadata.get('doc', '')})")
                ok = False
            continue
        try:
            val = _convert(raw[key], hints[key])
        except TypeError as e:
            problems.append(f"{name}.{key}: {e}")
            ok = False
            continue
        check = f.metadata.get("check")
        if check is not None and (msg := check(val)) is not None:
            problems.append(f"{name}.{key}: {msg}")
            ok = False
            continue
        values[key] = val
    if not ok:
        return None
    try:
        return cls(**values)
    except ValueError as e:  # a section's own consistency check (the [coupling] closure)
        problems.append(f"[{name}]: {e}")
        return None


def case_from_dict(data: Mapping[str, Any], source: str = "<memory>") -> Case:
    """Validate a parsed case; raise ``CaseError`` listing every problem."""
    problems: list[str] = []
    for key in data:
        if key not in SECTIONS:
            problems.append(f"[{key}]: unknown section{_suggest(key, SECTIONS, '[{}]')}")
    built = {}
    for name, cls in SECTIONS.items():
        default = next(f for f in fields(Case) if f.name == name)
        if name not in data:
            if default.default is MISSING and default.default_factory is MISSING:
                problems.append(f"[{name}]: missing section")
            continue
        if name in LIST_SECTIONS:
            raw = data[name]
            if not isinstance(raw, list):
                problems.append(f"[[{name}]]: must be an array of tables ([[{name}]])")
                continue
            items = [_build_section(cls, f"{name}[{i}]", r, problems) for i, r in enumerate(raw)]
            built[name] = None if any(x is None for x in items) else items
            continue
        built[name] = _build_section(cls, name, data[name], problems)
    if problems or any(v is None for v in built.values()):
        raise CaseError(source, problems)
    case = Case(**built, source=source)
    if more := case.problems():
        raise CaseError(source, more)
    return case


def parse_override(text: str) -> tuple[list[str], Any]:
    """``section.key=value`` -> (["section", "key"], value); the value is read as TOML, and a
    bare word that is not valid TOML is taken as a string (``solver.kind=mumps``)."""
    if "=" not in text:
        raise ValueError(f"override {text!r} must look like section.key=value")
    path, _, raw = text.partition("=")
    keys = path.strip().split(".")
    if len(keys) < 2 or not all(keys):
        raise ValueError(f"override {text!r}: the key must be section.key")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return keys, value


def apply_overrides(data: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """A copy of ``data`` with each ``section.key=value`` set. In a list of tables
    (``[[walls]]``, ``[[gauges]]``) an entry is named by its ``name`` or its index:
    ``walls.gate.velocity=[0, 1]``, ``gauges.0.x=0.5``."""
    import copy

    out = copy.deepcopy(data)
    for text in overrides:
        keys, value = parse_override(text)
        node = out
        for k in keys[:-1]:
            node = _entry(node, k, text) if isinstance(node, list) else node.setdefault(k, {})
            if not isinstance(node, dict | list):
                raise ValueError(f"override {text!r}: {k} is not a table")
        if isinstance(node, list):
            raise ValueError(f"override {text!r}: name an entry of {keys[-2]}, then its key")
        node[keys[-1]] = value
    return out


def _entry(entries: list, key: str, text: str) -> dict:
    """The entry of a list of tables named ``key`` (its ``name``, or its index)."""
    named = [e for e in entries if isinstance(e, dict) and e.get("name") == key]
    if named:
        return named[0]
    if key.isdigit() and int(key) < len(entries):
        return entries[int(key)]
    names = [e.get("name") for e in entries if isinstance(e, dict)]
    raise ValueError(f"override {text!r}: no entry named {key!r} (the entries: {names})")


def _type_name(hint: Any) -> str:
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return " or ".join(_type_name(a) for a in args) + " (optional)"
    if typing.get_origin(hint) is list:
        return f"list of {_type_name(typing.get_args(hint)[0])}"
    return getattr(hint, "__name__", str(hint))


def reference() -> str:
    """Every section and key of a case file, as Markdown: type, default, unit, meaning.

    Made from the section dataclasses, so it cannot fall behind them; ``pfemdem keys``
    prints it and docs/case_keys.md holds it (a test compares the two)."""
    lines = [
        "# Case-file keys",
        "",
        "Generated by `pfemdem keys` from the case sections (`pfemdem_fenicsx/case/`, and",
        "`[coupling]` from `pfemdem_fenicsx/coupling/closure.py`). A key without a default is",
        "required when its section is given; `[[walls]]`, `[[gauges]]`, `[[probes]]` and",
        "`[[pressure_sensors]]` are lists of tables.",
    ]
    for name, cls in SECTIONS.items():
        header = f"[[{name}]]" if name in LIST_SECTIONS else f"[{name}]"
        lines += ["", f"## `{header}`", "", "| key | type | default | unit | meaning |"]
        lines += ["|---|---|---|---|---|"]
        hints = typing.get_type_hints(cls)
        for f in fields(cls):
            if f.default is not MISSING:
                default = repr(f.default)
            elif f.default_factory is not MISSING:
                default = repr(f.default_factory())
            else:
                default = "required"
            doc = f.metadata.get("doc", "").replace("|", "\\|")
            unit = f.metadata.get("unit", "")
            lines.append(
                f"| `{f.name}` | {_type_name(hints[f.name])} | {default} | {unit} | {doc} |"
            )
    return "\n".join(lines) + "\n"


def load_case(path: str | Path, overrides: Sequence[str] = ()) -> Case:
    """Read, override and validate a case file."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise CaseError(str(path), ["file not found"]) from None
    except tomllib.TOMLDecodeError as e:
        raise CaseError(str(path), [f"not valid TOML: {e}"]) from None
    try:
        data = apply_overrides(data, overrides)
    except ValueError as e:
        raise CaseError(str(path), [str(e)]) from None
    return case_from_dict(data, source=str(path))
