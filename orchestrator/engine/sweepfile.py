"""Sweep files: YAML overrides on a named base, expanded into validated, unique TrialSpecs.

    name: anchor_count            # optional: MLflow experiment and reports/<name>/ (default: stem)
    description: free text        # optional
    base: franka_stack            # required: a base of orchestrator/engine/bases.py
    set: {method: anchor}         # optional: fixed overrides (nested mappings or dotted keys)
    axes:                         # optional: every key is its own group
      N: [50, 100, 150]
      train.stage1_epochs: [100, 200]
    zip:                          # optional: a list of groups; keys in one group are zipped
      - {method: [diverse, aca], K: [0, 6]}
    grids:                        # optional: a list of grids, each its own set, axes, zip, seeds
      - {set: {policy.kind: knn}, axes: {K: [0, 2, 24]}, seeds: 5}
      - {set: {policy.kind: flow}, axes: {K: [0, 2]}}
    seeds: 3                      # optional: n (seeds 0..n-1) or a list; default [0]

The rule is robomimic's: keys of one group are zipped, groups are crossed (axes in file order,
then zip groups, then seeds innermost). With `grids`, each grid's groups are crossed with the
top-level ones, its `set` laid over the top-level `set` and its `seeds` (if given) replacing the
top-level ones; the sweep is the union of the grids
(a trial two grids share is listed once), so a sweep can hold grids of different shapes, e.g.
a fine K grid for one policy and a coarse one for its controls. Every problem is a BadInput
naming the file, the key and the fix, raised before anything is written or any Ray work starts.
"""

from __future__ import annotations

import difflib
import itertools
import math
import re
from collections.abc import Collection, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from analysis.regimes import REGIME_FIELDS
from orchestrator.engine.bases import BASES, get_base
from orchestrator.engine.errors import BadInput
from workers.spec import TrialSpec, flatten

TOP_KEYS = ("name", "description", "base", "set", "axes", "zip", "grids", "seeds")
GRID_KEYS = ("set", "axes", "zip", "seeds")
MAX_TRIALS = 100_000
"""The most trials one sweep file may expand to: a bigger grid is counted and refused before a
single spec is built (expanding 10^9 would take hours and grow without bound)."""
MAX_SEEDS = 1000
"""The most seeds a count may ask for (the list is built before the grid is counted)."""
MAX_ALIASED_NODES = 10_000
"""The most YAML nodes a file's aliases may add once expanded. An alias repeats a node without
copying it, so nine short lines of aliases of aliases (a "billion laughs") stand for 10^9
values, which anything that walks them (str(), a spec per value) builds in memory; a file's
own size bounds everything else."""


class _DuplicateKey(Exception):
    def __init__(self, key: object, first: int, again: int) -> None:
        self.key, self.first, self.again = key, first, again


class _AliasBomb(Exception):
    def __init__(self, problem: str) -> None:
        self.problem = problem


def _expanded_size(root: yaml.Node) -> tuple[int, int]:
    """(nodes, nodes with every alias expanded) of a composed document, counted without
    expanding anything: a node's expanded size is computed once, however often it is aliased."""
    sizes: dict[int, int] = {}
    open_: set[int] = set()

    def size(node: yaml.Node) -> int:
        key = id(node)
        if key in sizes:
            return sizes[key]
        if key in open_:
            raise _AliasBomb("an alias inside the very node it names expands without end")
        open_.add(key)
        if isinstance(node, yaml.MappingNode):
            children = [n for pair in node.value for n in pair]
        else:
            children = node.value if isinstance(node, yaml.SequenceNode) else []
        sizes[key] = 1 + sum(size(child) for child in children)
        open_.discard(key)
        return sizes[key]

    total = size(root)
    return len(sizes), total


MERGE_TAG = "tag:yaml.org,2002:merge"


class _UniqueKeyLoader(yaml.SafeLoader):
    """YAML's safe loader, refusing a key given twice in one mapping (YAML keeps the last one
    silently, so a sweep would run what its author did not write) and aliases that expand past
    MAX_ALIASED_NODES."""

    def compose_document(self):
        node = super().compose_document()
        if node is not None:
            own, expanded = _expanded_size(node)
            if expanded - own > MAX_ALIASED_NODES:
                raise _AliasBomb(
                    f"its aliases expand to {expanded - own:,} more values, over the limit "
                    f"of {MAX_ALIASED_NODES:,}"
                )
        return node

    def construct_mapping(self, node, deep=False):
        seen: dict[object, int] = {}
        for key_node, _ in node.value:
            if key_node.tag == MERGE_TAG:
                # `<<: *base` (YAML 1.1): its keys are the defaults that the mapping's own keys
                # override, so they are no duplicates; SafeLoader merges them.
                continue
            key = self.construct_object(key_node, deep=deep)
            line = key_node.start_mark.line + 1
            if key in seen:
                raise _DuplicateKey(key, seen[key], line)
            seen[key] = line
        return super().construct_mapping(node, deep=deep)


NAME = re.compile(r"^[A-Za-z0-9_.-]{1,100}$")
"""A sweep's or a study's name: it names an MLflow experiment and a reports folder, so it is
a file name (a study's reports folder adds 'study_') well within a file system's 255 bytes."""
MAX_DESCRIPTION = 10_000
"""The longest description: it goes into the experiment's description tag, which a store
keeps in a column of bounded size (MLflow's tag values)."""


@dataclass(frozen=True)
class Trial:
    """One expanded trial and the swept values that produced it (`cell`, seed excluded)."""

    spec: TrialSpec
    cell: Mapping[str, Any]


@dataclass(frozen=True)
class Sweep:
    name: str
    path: Path
    base: str
    description: str
    text: str
    trials: tuple[Trial, ...]
    groups: tuple[tuple[str, ...], ...]
    """The swept keys, one tuple per group (an axis alone, or a zip group), in file order."""
    sets: Mapping[str, Any] = field(default_factory=dict)
    """The command line's --set values laid over the file's `set` (flat keys)."""

    @property
    def specs(self) -> list[TrialSpec]:
        return [t.spec for t in self.trials]

    @property
    def swept_keys(self) -> tuple[str, ...]:
        # Once each: several grids may sweep the same keys.
        return tuple(dict.fromkeys(k for group in self.groups for k in group))


def _spec_keys() -> dict[str, type[BaseModel] | None]:
    """Every key a sweep may set: TrialSpec fields and dotted nested fields ('train.hidden').
    The value is the nested model class for nested fields' parents, else None."""
    keys: dict[str, type[BaseModel] | None] = {}
    for name, info in TrialSpec.model_fields.items():
        nested = info.annotation if isinstance(info.annotation, type) else None
        if nested is not None and issubclass(nested, BaseModel):
            keys[name] = nested
            keys.update({f"{name}.{sub}": None for sub in nested.model_fields})
        elif name != "seed":
            keys[name] = None
    return keys


SPEC_KEYS = _spec_keys()


def _field(key: str):
    """The pydantic FieldInfo of a TrialSpec key, dotted keys included."""
    head, _, sub = key.partition(".")
    info = TrialSpec.model_fields[head]
    return SPEC_KEYS[head].model_fields[sub] if sub else info


REGIME_DEFAULTS = {key: _field(key).default for key in REGIME_FIELDS}
"""TrialSpec's defaults of the fields that name a regime, for analysis.regimes (which reads
results only and may not import workers)."""


def _takes_bool(key: str) -> bool:
    """Whether the field's type admits a boolean (YAML reads yes/no/true/false as booleans,
    which pydantic would otherwise take as 1 and 0)."""
    ann = _field(key).annotation
    return ann is bool or bool in getattr(ann, "__args__", ())


def _at(section: str, key: object) -> str:
    return f"{section}.{key}" if section else str(key)


class _Reader:
    """Validates one file's structure; every error names this file, or --set for a key the
    command line set (`given`)."""

    def __init__(self, where: str | Path, given: Collection[str] = ()) -> None:
        self.where = str(where)
        self.given = frozenset(given)

    def fail(self, key: str, problem: str, fix: str = "") -> BadInput:
        return BadInput("--set" if key in self.given else self.where, key, problem, fix)

    def check_key(self, section: str, key: Any) -> str:
        if key == "seed":
            raise self.fail(
                _at(section, "seed"),
                "seeds are swept by the top-level 'seeds' key",
                "write 'seeds: 3' or 'seeds: [0, 1, 2]'",
            )
        if not isinstance(key, str) or key not in SPEC_KEYS:
            near = difflib.get_close_matches(str(key), SPEC_KEYS, n=1)
            hint = f"did you mean '{near[0]}'?" if near else "see TrialSpec in workers/spec.py"
            raise self.fail(_at(section, key), "not a TrialSpec field", hint)
        return key

    def value(self, section: str, key: str, v: Any) -> Any:
        if isinstance(v, bool) and not _takes_bool(key):
            raise self.fail(
                _at(section, key), f"{str(v).lower()} is a boolean, not a value for {key}",
                "write a number or a name (quote it if it reads as yes/no/true/false)",
            )  # fmt: skip
        return v

    def flat_mapping(self, section: str, value: Any) -> dict[str, Any]:
        """A mapping of overrides, nested settings flattened to dotted keys."""
        if not isinstance(value, Mapping):
            raise self.fail(
                section,
                f"expected a mapping, got {type(value).__name__}",
                "write 'key: value' lines under it",
            )
        out: dict[str, Any] = {}
        for key, v in value.items():
            key = self.check_key(section, key)
            if SPEC_KEYS[key] is not None and isinstance(v, Mapping):
                out.update(self.flat_mapping(section, {f"{key}.{k}": x for k, x in v.items()}))
            elif section in ("set", ""):
                out[key] = self.value(section, key, v)
            else:
                out[key] = v
        return out

    def axis_values(self, section: str, key: str, values: Any) -> list[Any]:
        if not isinstance(values, list) or not values:
            raise self.fail(
                f"{section}.{key}",
                "an axis needs a non-empty list of values",
                f"write '{key}: [a, b, ...]' or move it to 'set'",
            )
        for v in values:
            if isinstance(v, (Mapping, list)):
                raise self.fail(
                    f"{section}.{key}",
                    "axis values must be scalars",
                    "sweep nested settings by dotted keys, e.g. 'train.stage1_epochs'",
                )
            self.value(section, key, v)
        return values

    def seeds(self, value: Any) -> list[int]:
        if value is None:
            return [0]
        if isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= MAX_SEEDS:
            return list(range(value))
        ok = (
            isinstance(value, list)
            and value
            and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in value)
        )
        if not ok or len(set(value)) != len(value):
            shown = value if len(repr(value)) <= 80 else f"{repr(value)[:80]}..."
            raise self.fail(
                "seeds",
                f"{shown} is not a count in 1..{MAX_SEEDS} or a list of distinct seeds >= 0",
                "write 'seeds: 3' or 'seeds: [0, 1, 2]'",
            )
        return value


@dataclass(frozen=True)
class YamlFile:
    """A kind of YAML input file, as its errors name it."""

    noun: str
    home: str
    """Where files of the kind live, for the fix of a wrong path."""
    example: str
    keys: tuple[str, ...]
    """The top-level keys it may have."""


SWEEP_FILE = YamlFile("sweep file", "sweeps/", "sweeps/smoke.yaml", TOP_KEYS)


def read_yaml(path: Path, kind: YamlFile = SWEEP_FILE) -> tuple[str, dict[str, Any]]:
    """(text, mapping) of a YAML input file; every problem a BadInput naming the file."""
    where = str(path)
    if path.is_dir():
        raise BadInput(
            where, "", "is a directory", f"name a {kind.noun} in it, e.g. {kind.example}"
        )
    if not path.is_file():
        raise BadInput(
            where, "", f"no such {kind.noun}", f"check the path ({kind.noun}s live in {kind.home})"
        )
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise BadInput(
            where, "", f"not UTF-8 text (byte 0x{raw[e.start]:02x} at offset {e.start})",
            "save the file as UTF-8",
        ) from None  # fmt: skip
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass
    except _DuplicateKey as e:
        raise BadInput(
            where, str(e.key), f"given twice in one mapping (lines {e.first} and {e.again})",
            "keep one",
        ) from None  # fmt: skip
    except _AliasBomb as e:
        raise BadInput(where, "", e.problem, "write the values out, or alias less") from None
    except RecursionError:  # PyYAML composes nested collections recursively
        raise BadInput(where, "", "nested too deeply", "flatten the file") from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        line = f" at line {mark.line + 1}" if mark else ""
        problem = getattr(e, "problem", None) or "unreadable"
        raise BadInput(where, "", f"invalid YAML{line}: {problem}", "fix the syntax") from None
    if not isinstance(data, dict):
        raise BadInput(where, "", f"a {kind.noun} is a YAML mapping", f"start from {kind.example}")
    unknown = [k for k in data if k not in kind.keys]
    if unknown:
        raise BadInput(
            where, str(unknown[0]), "unknown top-level key", f"use {', '.join(kind.keys)}"
        )
    return text, data


def _groups(
    data: dict[str, Any], r: _Reader, where: str = ""
) -> list[tuple[tuple[str, ...], list[tuple]]]:
    """[(keys, rows)]: one group per axis, one per zip entry; rows are value tuples. `where`
    prefixes the sections named in errors (a grid's 'grids[1].')."""
    groups = []
    axes = f"{where}axes"
    for key, values in r.flat_mapping(axes, data.get("axes") or {}).items():
        groups.append(((key,), [(v,) for v in r.axis_values(axes, key, values)]))
    zips = data.get("zip") or []
    if not isinstance(zips, list):
        raise r.fail(
            f"{where}zip",
            "expected a list of groups",
            "write '- {key: [..], other: [..]}' entries",
        )
    for i, group in enumerate(zips):
        flat = r.flat_mapping(f"{where}zip[{i}]", group)
        cols = [r.axis_values(f"{where}zip[{i}]", k, v) for k, v in flat.items()]
        if len({len(c) for c in cols}) > 1:
            lengths = ", ".join(f"{k}: {len(c)}" for k, c in zip(flat, cols, strict=True))
            raise r.fail(
                f"{where}zip[{i}]",
                f"zipped lists differ in length ({lengths})",
                "give every key of a zip group the same number of values",
            )
        groups.append((tuple(flat), list(zip(*cols, strict=True))))
    return groups


def _unflatten(flat: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in flat.items():
        head, _, sub = key.partition(".")
        if sub:
            out.setdefault(head, {})[sub] = value
        else:
            out[head] = value
    return out


_TYPE_FIX = {
    "int_parsing": "write a whole number",
    "int_from_float": "write a whole number",
    "float_parsing": "write a number",
    "int_type": "write a whole number",
    "float_type": "write a number",
    "string_type": "quote it as one string",
}
"""The fix to suggest for pydantic's type errors, by error type."""
_BOUNDS = {
    "less_than_equal": ("le", "over the limit of", "use at most"),
    "less_than": ("lt", "not below the limit of", "use less than"),
    "greater_than_equal": ("ge", "below the least value,", "use at least"),
    "greater_than": ("gt", "not above the least value,", "use more than"),
}
"""pydantic's bound errors, by type: (its context key, the problem, the fix)."""
_UNION_MEMBER = re.compile(r"int|float|str|bool|literal\[.*\]")
"""Where pydantic names the member of a union (`policy.bandwidth`'s float) in an error's loc."""


def _shown(value: Any) -> str:
    text = str(value)
    return text if len(text) <= 40 else f"{text[:20]}...({len(text)} characters)"


def validation_problem(e: ValidationError) -> tuple[str, str]:
    """(key, problem) from pydantic's first error that is not a missing field (a field left
    out is mostly one TrialSpec could not derive from a bad one); TrialSpec's own checks start
    with 'key: '."""
    errors = e.errors()
    err = next((x for x in errors if x["type"] != "missing"), errors[0])
    msg = str(err["msg"]).removeprefix("Value error, ")
    if err["type"] in _TYPE_FIX:
        msg = f"{msg}, got {err['input']!r}; {_TYPE_FIX[err['type']]}"
    elif err["type"] == "finite_number":
        msg = f"{_shown(err['input'])} is not a finite number; give a finite value"
    elif err["type"] in _BOUNDS:
        key, problem, fix = _BOUNDS[err["type"]]
        bound = err["ctx"][key]
        msg = f"{_shown(err['input'])} is {problem} {bound}; {fix} {bound}"
    loc = [str(p) for p in err["loc"] if not _UNION_MEMBER.fullmatch(str(p))]
    if loc:
        return ".".join(loc), msg
    head, sep, rest = msg.partition(": ")
    if sep and re.fullmatch(r"[\w./]+", head):
        return head, rest
    return "", msg


def _cell_text(cell: Mapping[str, Any], seed: int) -> str:
    return ", ".join(f"{k}={v}" for k, v in {**cell, "seed": seed}.items())


def _resolve(data: dict[str, Any], r: _Reader) -> tuple[str, dict[str, Any], dict[str, Any]]:
    """(base name, the base's fields, the 'set' overrides), both flat."""
    base = data.get("base")
    if base not in BASES:
        raise r.fail(
            "base",
            f"unknown base {base!r}" if base else "missing",
            f"use one of {', '.join(BASES)} (orchestrator/engine/bases.py)",
        )
    return base, flatten(get_base(base)), r.flat_mapping("set", data.get("set") or {})


def _expand(r: _Reader, fixed: dict[str, Any], groups, seeds: list[int]) -> list[Trial]:
    """The cross product of the groups and seeds, each validated into a TrialSpec."""
    swept = ",".join(k for keys, _ in groups for k in keys)
    trials: list[Trial] = []
    seen: dict[str, str] = {}
    for rows in itertools.product(*[rows for _, rows in groups]):
        cell = {
            k: v
            for (keys, _), row in zip(groups, rows, strict=True)
            for k, v in zip(keys, row, strict=True)
        }
        for seed in seeds:
            where = _cell_text(cell, seed)
            try:
                spec = TrialSpec.model_validate(_unflatten(fixed | cell | {"seed": seed}))
            except ValidationError as e:
                key, problem = validation_problem(e)
                raise r.fail(key, f"{problem} (in the trial {where})") from None
            if spec.trial_id in seen:
                raise r.fail(
                    swept or "set",
                    f"the trials {seen[spec.trial_id]} and {where} are the same trial",
                    "remove the duplicate value or the axis that has no effect",
                )
            seen[spec.trial_id] = where
            trials.append(Trial(spec, cell))
    return trials


def check_name(where: str, name: Any) -> None:
    """Refuses a name that is not a slug of 1 to 100 letters, digits, '_', '-' and '.'."""
    if not isinstance(name, str) or not NAME.match(name):
        shown = repr(_shown(name) if isinstance(name, str) else name)
        raise BadInput(
            where, "name", f"{shown} is not a plain name of at most 100 characters",
            "use up to 100 letters, digits, '_', '-', '.'",
        )  # fmt: skip


def check_description(where: str, desc: Any) -> str | None:
    """The description (None where 'description:' has nothing after it), text of at most
    MAX_DESCRIPTION characters."""
    if desc is not None and not isinstance(desc, str):
        raise BadInput(
            where,
            "description",
            f"expected text, got a {type(desc).__name__}",
            "quote it as one string",
        )
    if desc is not None and len(desc) > MAX_DESCRIPTION:
        raise BadInput(
            where, "description", f"{len(desc):,} characters, over the limit of {MAX_DESCRIPTION:,}",
            "shorten it, and keep notes in the file's comments",
        )  # fmt: skip
    return desc


def parse_set(item: str) -> tuple[str, Any]:
    """One `--set KEY=VALUE`: a TrialSpec key (dotted for a nested field) and its value, read
    as YAML reads a file's value; a BadInput naming --set otherwise."""
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise BadInput("--set", "", f"{item!r} is not KEY=VALUE", "write e.g. --set sigma=0.1")
    r = _Reader("--set", (key,))
    r.check_key("", key)
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        raise BadInput("--set", key, f"{text!r} is no YAML value", "quote it") from None
    return key, r.value("", key, value)


def parse_sets(items: Iterable[str]) -> dict[str, Any]:
    """The --set values of a command line, flat (dotted keys), each key once."""
    out: dict[str, Any] = {}
    for item in items:
        key, value = parse_set(item)
        flat = _Reader("--set", (key,)).flat_mapping("", {key: value})
        for k, v in flat.items():
            if k in out:
                raise BadInput("--set", k, "given twice", "keep one")
            out[k] = v
    return out


def load_sweep(path: str | Path, sets: Mapping[str, Any] | None = None) -> Sweep:
    """Reads, validates and expands one sweep file (see the module docstring). `sets` (flat, as
    parse_sets gives them) are laid over the file's `set`, as if written there: a trial's id
    changes as it would for a value of the file, and without them nothing changes."""
    path = Path(path)
    sets = dict(sets or {})
    r = _Reader(path, sets)
    text, data = read_yaml(path)
    name = data.get("name", path.stem)
    check_name(str(path), name)
    desc = check_description(str(path), data.get("description"))
    base, base_fields, overrides = _resolve(data, r)
    overrides |= sets
    top = _groups(data, r)
    top_seeds = r.seeds(data.get("seeds"))
    trials: dict[str, Trial] = {}
    all_groups: dict[tuple[str, ...], None] = {}
    grids = _grids(data, r)
    for where, grid in grids:
        extra = r.flat_mapping(f"{where}set", grid.get("set") or {})
        groups = top + _groups(grid, r, where)
        seeds = r.seeds(grid["seeds"]) if "seeds" in grid else top_seeds
        swept = [k for keys, _ in groups for k in keys]
        for key in sets.keys() & {*swept, *extra}:
            raise BadInput(
                "--set", key, f"the sweep file {path} varies it (in 'axes', 'zip' or a grid)",
                f"drop --set {key}, or change the file",
            )  # fmt: skip
        # A grid's set overrides the top-level one (base < set < the grid's set); a swept key
        # may be set nowhere else.
        for key in swept:
            if key in overrides or key in extra or swept.count(key) > 1:
                raise r.fail(
                    key, "is given more than once (in 'set', 'axes', 'zip' or a grid)", "keep one"
                )
        count = math.prod(len(rows) for _, rows in groups) * len(seeds)
        if count > MAX_TRIALS:
            raise r.fail(
                ",".join(swept) or "seeds",
                f"the grid expands to {count:,} trials, over the limit of {MAX_TRIALS:,}",
                "split it into several sweep files or sweep fewer values",
            )
        for t in _expand(r, base_fields | overrides | extra, groups, seeds):
            trials.setdefault(t.spec.trial_id, t)
        all_groups.update(dict.fromkeys(keys for keys, _ in groups))
        # A key that grids set to different values is swept too: the report's rows tell it.
        all_groups.update(dict.fromkeys((k,) for k in extra if len(grids) > 1))
    return Sweep(
        name, path, base, desc or "", text, tuple(trials.values()), tuple(all_groups), sets
    )  # fmt: skip


def _grids(data: dict[str, Any], r: _Reader) -> list[tuple[str, dict[str, Any]]]:
    """[(error prefix, grid)]: the file's grids, or the file itself as its one grid."""
    grids = data.get("grids")
    if grids is None:
        return [("", {})]
    if not isinstance(grids, list) or not grids:
        raise r.fail("grids", "expected a non-empty list of grids", "write '- {set: .., axes: ..}'")
    out = []
    for i, grid in enumerate(grids):
        if not isinstance(grid, dict) or set(grid) - set(GRID_KEYS):
            extra = sorted(set(grid) - set(GRID_KEYS)) if isinstance(grid, dict) else grid
            raise r.fail(f"grids[{i}]", f"unknown entries {extra}", f"use {', '.join(GRID_KEYS)}")
        out.append((f"grids[{i}].", grid))
    return out


def expand(path: str | Path) -> list[TrialSpec]:
    """Every TrialSpec of a sweep file, in expansion order."""
    return load_sweep(path).specs
