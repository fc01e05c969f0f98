"""Mutated shipped configurations: :func:`runtime.config.load_config` either accepts the file or
raises :class:`~runtime.config.loader.ConfigError` whose every issue names a position
(``FILE:LINE:COL: ...``) in a file that was read, never another exception.

The sources are the shipped files of ``config/examples/`` (without the scenario and simulator
files, which are not configurations) and ``config/templates/`` (which ``!include`` a device
map). The directories are copied once into a temporary directory, so a mutant sits beside the
files it names (DBC files, scenarios, included device maps); a mutant of a configuration is
written beside it as ``NAME.mutant.yaml``, a mutant of an included file replaces that file's
copy for one example.

Mutations work on the YAML text, at the positions PyYAML's composer gives its nodes (comments,
tags and includes stay as they are): replace a scalar value (another type, NaN, infinities,
negative, huge, empty string, YAML tags, aliases), replace a number by an extreme one (NaN,
infinities, integers beyond the float range, the float extremes, zero), delete a mapping
entry, add an unknown key, rename a key, duplicate an entry, truncate the text, insert a
character, insert bytes that are not UTF-8; and ``--set`` overrides of any key and value.

On top of "no other exception":

* a success never holds a non-finite number outside ``bus_options`` (the only mapping passed
  on unchecked, to ``can.Bus``): a NaN or infinity is refused wherever it is written;
* an added unknown key is refused (except inside ``bus_options``);
* a duplicated key is refused, at the line of the duplicate.
"""

from __future__ import annotations

import json
import math
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from runtime.config import load_config
from runtime.config.loader import OVERRIDE_FILE, ConfigError, load_yaml
from tests.properties import bounded

REPO = Path(__file__).resolve().parents[2]
SOURCE_DIRS = ("examples", "templates")


def _sources() -> list[tuple[str, str]]:
    out = []
    for d in SOURCE_DIRS:
        for p in sorted((REPO / "config" / d).glob("*.yaml")):
            if not p.name.endswith((".scenario.yaml", ".plant.yaml", ".faults.yaml")):
                out.append((d, p.name))
    return out


SOURCES = _sources()
#: (directory, configuration, file it includes): the targets of mutations of included files
INCLUDED = [(d, n, inc) for d, n in SOURCES
            for inc in re.findall(r"!include\s+(\S+)", (REPO / "config" / d / n).read_text())]
FREE_FORM = "bus_options"
"""The one mapping whose keys and values the validator passes on unchecked (to ``can.Bus``)."""


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    """A copy of ``config/examples`` and ``config/templates`` (with their device files)."""
    root = tmp_path_factory.mktemp("configs")
    for d in SOURCE_DIRS:
        shutil.copytree(REPO / "config" / d, root / d)
    return root


def test_there_are_sources_and_includes():
    assert len(SOURCES) >= 7
    assert INCLUDED, "no shipped configuration uses !include any more"


# ------------------------------------------------------------------------ YAML text structure
@dataclass(frozen=True)
class Entry:
    """One ``key: value`` of a mapping; ``path`` is the key path of the mapping."""

    mapping: MappingNode
    key: Node
    value: Node
    path: tuple


@dataclass
class Structure:
    scalars: list[tuple[ScalarNode, tuple]]   # scalar values (not keys) and their key paths
    entries: list[Entry]


def structure(text: str) -> Structure:
    root = yaml.compose(text, Loader=yaml.SafeLoader)
    s = Structure([], [])

    def walk(node: Node, path: tuple) -> None:
        if isinstance(node, MappingNode):
            for k, v in node.value:
                s.entries.append(Entry(node, k, v, path))
                walk(v, path + (k.value,))
        elif isinstance(node, SequenceNode):
            for i, v in enumerate(node.value):
                walk(v, path + (i,))
        elif isinstance(node, ScalarNode):
            s.scalars.append((node, path))

    if root is not None:
        walk(root, ())
    return s


def _lines(text: str) -> list[str]:
    return text.splitlines(keepends=True)


def block_span(text: str, e: Entry) -> tuple[int, int]:
    """The 0-based lines ``[first, end)`` of a block-style entry: its key's line and every
    following line that is blank, a comment or indented deeper than the key."""
    lines = _lines(text)
    first = e.key.start_mark.line
    col = e.key.start_mark.column
    end = first + 1
    while end < len(lines):
        body = lines[end].strip()
        indent = len(lines[end]) - len(lines[end].lstrip(" "))
        if body and not body.startswith("#") and indent <= col:
            break
        end += 1
    return first, end


def delete_entry(text: str, e: Entry) -> str:
    if e.mapping.flow_style:
        a, b = e.key.start_mark.index, e.value.end_mark.index
        m = re.match(r"\s*,\s*", text[b:])
        if m:
            b += m.end()
        else:
            m = re.search(r",\s*$", text[:a])
            if m:
                a = m.start()
        return text[:a] + text[b:]
    lines = _lines(text)
    first, end = block_span(text, e)
    prefix = lines[first][:e.key.start_mark.column]
    keep = [prefix.rstrip() + "\n"] if "-" in prefix else []     # keep the item's dash
    return "".join(lines[:first] + keep + lines[end:])


def insert_entry(text: str, e: Entry, entry_text: str) -> str:
    """``entry_text`` (``key: value`` on one line) as a new entry just before ``e``."""
    a = e.key.start_mark.index
    if e.mapping.flow_style:
        return text[:a] + entry_text + ", " + text[a:]
    return text[:a] + entry_text + "\n" + " " * e.key.start_mark.column + text[a:]


def duplicate_entry(text: str, e: Entry) -> tuple[str, int]:
    """``e`` given twice; returns the text and the 1-based line of the copy's key."""
    if e.mapping.flow_style:
        b = e.value.end_mark.index
        copy = text[e.key.start_mark.index:b]
        return text[:b] + ", " + copy + text[b:], e.value.end_mark.line + 1
    if not text.endswith("\n"):
        text += "\n"
    lines = _lines(text)
    first, end = block_span(text, e)
    col = e.key.start_mark.column
    copy = [" " * col + lines[first][col:]] + lines[first + 1:end]
    if not copy[-1].endswith("\n"):
        copy[-1] += "\n"
    return "".join(lines[:end] + copy + lines[end:]), end + 1


# ------------------------------------------------------------------------------ strategies
def yaml_float(x: float) -> str:
    if math.isnan(x):
        return ".nan"
    if math.isinf(x):
        return ".inf" if x > 0 else "-.inf"
    return repr(x)


TEXT = st.text(st.characters(blacklist_categories=("Cs",)), max_size=16)
TOKENS = st.one_of(
    st.sampled_from([
        ".nan", ".NaN", ".inf", "-.inf", "1e400", "-1e400", "1e-400", "-1", "-1.0", "0",
        "-0.0", "1e300", "-1e300", "1.7976931348623157e308", "99999999999999999999999999",
        "-99999999999999999999999999", "0x7FFFFFFF", "0o777", '""', "''", "null", "~", "true",
        "false", "[]", "{}", "[1, 2, 3]", "[.nan, 1]", "{a: 1}", '"abc"', "abc", '"\\0"',
        '"1.5"', '"x\\ny"', "2001-12-14", "!!binary aGVsbG8=", "!!float 1",
        "!include nowhere.yaml", "!include", "!foo bar", "*undefined", "&a 1",
        "1" + "0" * 400, "-" + "9" * 400,       # integers beyond the float range
    ]),
    st.floats().map(yaml_float),
    st.integers(-2**80, 2**80).map(str),
    TEXT.map(json.dumps),
)
EXTREME = st.sampled_from([".nan", ".NaN", ".inf", "-.inf", "+.inf", "1e400", "-1e400",
                           "[.nan, 1]", "[0, .inf]", "1" + "0" * 400, "-" + "9" * 400, "1e308",
                           "-1e308", "5e-324", "1e-300", "0", "-0.0", "-1", "2147483648"])
"""Numbers at and beyond the edges: NaN, infinities, integers no float holds, the largest and
smallest floats, zero, negative."""
NUMBER_TAGS = ("tag:yaml.org,2002:int", "tag:yaml.org,2002:float")
KEYS = st.one_of(st.sampled_from(["zz_unknown", "op_hihg", "Kind", "period ", "tunning", "1",
                                  "true", "x.y", "~"]),
                 st.from_regex(r"[a-z_][a-z0-9_]{0,12}", fullmatch=True))


# ---------------------------------------------------------------------------------- checking
def read(path: Path) -> str:
    return path.read_text(encoding="utf-8")


def load(path: Path, workspace: Path, overrides=()):
    """``(config, None)`` or ``(None, ConfigError)``, after checking every issue's position:
    a file of the workspace and a line inside it, or the N-th ``--set`` option; the message
    prefixed ``FILE:LINE:COL: ``."""
    try:
        return load_config(path, overrides), None
    except ConfigError as exc:
        assert exc.issues
        for issue in exc.issues:
            m = issue.mark
            assert m is not None, issue
            assert str(issue).startswith(f"{m.file}:{m.line}:{m.column}: "), str(issue)
            assert issue.message.strip(), issue
            if m.file == OVERRIDE_FILE:
                assert 1 <= m.line <= len(overrides) and m.column >= 1, issue
                continue
            f = Path(m.file).resolve()
            assert f.is_relative_to(workspace.resolve()) and f.is_file(), issue
            n = f.read_bytes().count(b"\n") + 1
            assert 1 <= m.line <= n + 1 and m.column >= 1, issue
        assert re.match(r"^\S.*:\d+:\d+: ", str(exc)), str(exc)
        return None, exc


def non_finite(data, path=()) -> list[tuple]:
    """Key paths of the non-finite floats in loaded data."""
    if isinstance(data, float):
        return [] if math.isfinite(data) else [path]
    if isinstance(data, dict):
        return [p for k, v in data.items() for p in non_finite(v, path + (k,))]
    if isinstance(data, list):
        return [p for i, v in enumerate(data) for p in non_finite(v, path + (i,))]
    return []


def assert_sound(cfg) -> None:
    """A configuration that validated holds no NaN or infinity outside ``bus_options``."""
    for p in non_finite(cfg.doc.data):
        assert FREE_FORM in p, f"non-finite number accepted at {p}"


class Target:
    """Where one example's mutant goes: the file to mutate, the file to load, and the
    restoration of an included file's copy."""

    def __init__(self, workspace: Path, d: str, name: str, include: str | None):
        self.dir = workspace / d
        self.main = self.dir / name
        if include is None:
            self.file = self.dir / (Path(name).stem + ".mutant.yaml")
            self.load_path = self.file
            self.original = read(self.main)
        else:
            self.file = self.dir / include
            self.load_path = self.main
            self.original = read(REPO / "config" / d / include)

    def write(self, text: str | bytes) -> None:
        if isinstance(text, bytes):
            self.file.write_bytes(text)
        else:
            self.file.write_text(text, encoding="utf-8")

    def restore(self) -> None:
        if self.load_path == self.main:
            self.file.write_text(self.original, encoding="utf-8")


TARGETS = st.one_of(st.sampled_from([(d, n, None) for d, n in SOURCES]),
                    st.sampled_from(INCLUDED))


def mutate(data, text: str, kind: str):
    """One mutation of ``text`` drawn from ``data``: ``(new text or bytes, note)``; ``note``
    is the mapping path of an added key for ``add``, else ``None``."""
    s = structure(text)
    if kind == "replace":
        node, _ = data.draw(st.sampled_from(s.scalars))
        token = data.draw(TOKENS)
        return text[:node.start_mark.index] + token + text[node.end_mark.index:], None
    if kind == "number":
        # half of the time a loop's number: the tuning, model and limits reach the laws'
        # own constructors, beyond the schema
        numbers = [(n, p) for n, p in s.scalars if n.tag in NUMBER_TAGS] or s.scalars
        in_loops = [x for x in numbers if x[1][:1] == ("loops",)] or numbers
        node, _ = data.draw(st.sampled_from(in_loops) | st.sampled_from(numbers))
        token = data.draw(EXTREME)
        return text[:node.start_mark.index] + token + text[node.end_mark.index:], None
    if kind == "delete":
        return delete_entry(text, data.draw(st.sampled_from(s.entries))), None
    if kind == "add":
        e = data.draw(st.sampled_from(s.entries))
        existing = {k.value for k, _ in e.mapping.value}
        key = data.draw(KEYS.filter(lambda k: k not in existing))
        value = data.draw(st.sampled_from(["1", "x", ".nan", "{}", "[]", "null", "{a: 1}"]))
        return insert_entry(text, e, f"{json.dumps(key)}: {value}"), e.path
    if kind == "rename":
        e = data.draw(st.sampled_from(s.entries))
        key = data.draw(KEYS)
        k = e.key
        return text[:k.start_mark.index] + json.dumps(key) + text[k.end_mark.index:], None
    if kind == "truncate":
        return text[:data.draw(st.integers(0, len(text)))], None
    if kind == "char":
        i = data.draw(st.integers(0, len(text)))
        c = data.draw(st.sampled_from(["\t", "\x00", "\x07", "\x1b", "\x7f", "\x85", "\ufeff",
                                       "\ufffe", ":", "-", "#", "'", '"', "{", "[", "&", "*",
                                       "!", "%", "@", "`", "\n", "\u2028", "\u00e9"]))
        return text[:i] + c + text[i:], None
    if kind == "bytes":
        raw = text.encode("utf-8")
        i = data.draw(st.integers(0, len(raw)))
        junk = data.draw(st.sampled_from([b"\xff", b"\xfe\xff", b"\xc3", b"\xed\xa0\x80",
                                          b"\x80abc"]))
        return raw[:i] + junk + raw[i:], None
    raise AssertionError(kind)


def run(workspace: Path, target, kind: str, data):
    """Mutate ``target`` once (``kind``), load, check the outcome (:func:`load`,
    :func:`assert_sound`; an added key accepted only in ``bus_options``)."""
    t = Target(workspace, *target)
    new, added_at = mutate(data, t.original, kind)
    t.write(new)
    try:
        cfg, _ = load(t.load_path, workspace)
    finally:
        t.restore()
    if cfg is None:
        return
    assert_sound(cfg)
    if kind == "add":
        assert FREE_FORM in added_at, f"unknown key accepted in {t.file.name}: {added_at}"


@bounded(100)
@given(target=TARGETS, kind=st.sampled_from(["replace", "number"]), data=st.data())
def test_replaced_value_loads_or_names_a_position(workspace, target, kind, data):
    run(workspace, target, kind, data)


@bounded(80)
@given(target=TARGETS,
       kind=st.sampled_from(["delete", "add", "rename", "truncate", "char", "bytes"]),
       data=st.data())
def test_mangled_text_loads_or_names_a_position(workspace, target, kind, data):
    run(workspace, target, kind, data)


@bounded(30)
@given(target=TARGETS, data=st.data())
def test_duplicated_key_is_refused_at_the_duplicate(workspace, target, data):
    t = Target(workspace, *target)
    e = data.draw(st.sampled_from(structure(t.original).entries))
    new, line = duplicate_entry(t.original, e)
    t.write(new)
    try:
        cfg, exc = load(t.load_path, workspace)
    finally:
        t.restore()
    assert cfg is None, f"duplicate key {e.key.value!r} accepted"
    dup = [i for i in exc.issues if "duplicate key" in i.message]
    assert dup, str(exc)
    assert any(Path(i.mark.file).resolve() == t.file.resolve() and i.mark.line == line
               for i in dup), (line, str(exc))


def key_paths(data, prefix=()) -> list[str]:
    """Every dotted key path of loaded data (``loops.tic1.tuning.delta``,
    ``drivers.d.inputs.0``)."""
    out = [".".join(map(str, prefix))] if prefix else []
    if isinstance(data, dict):
        for k, v in data.items():
            out += key_paths(v, prefix + (k,))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            out += key_paths(v, prefix + (i,))
    return out


@bounded(40)
@given(target=st.sampled_from([(d, n) for d, n in SOURCES]), data=st.data())
def test_command_line_overrides_apply_or_name_the_option(workspace, target, data):
    """``--set KEY=VALUE`` overrides (:func:`runtime.config.loader.apply_overrides`) with
    existing and invented key paths and values of any type: loaded, or a ConfigError whose
    issues name a file position or the ``--set`` option (``--set:N:COL``)."""
    main = workspace / target[0] / target[1]
    paths = key_paths(load_yaml(main).data)
    key = st.one_of(st.sampled_from(paths),
                    st.sampled_from(paths).flatmap(lambda p: KEYS.map(lambda k: f"{p}.{k}")),
                    st.sampled_from(["", ".", "a..b", "loops.", ".scan", "=", "scan.period.x",
                                     "drivers.9", "loops.0"]))
    override = st.one_of(st.builds(lambda k, v: f"{k}={v}", key, TOKENS), TEXT)
    overrides = data.draw(st.lists(override, min_size=1, max_size=3))
    cfg, _ = load(main, workspace, overrides)
    if cfg is not None:
        assert_sound(cfg)
