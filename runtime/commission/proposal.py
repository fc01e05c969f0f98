"""A reviewed configuration proposal: the config text with one loop's new model and tuning.

The configuration file is edited as *text*, not re-emitted from data, so everything a person
wrote stays as it was: comments, key order, anchors, merge keys, ``!include`` tags, number
formats. Only the loop's ``model`` value and, when it is a mapping, its ``tuning`` value are
replaced; a key the loop inherits through a merge (``<<: *anchor``) is added to the loop's own
mapping instead (an explicit key wins over a merged one). Comment lines above the new values
name the identification method, the fit quality, the step made, the previous model and the
equation of every tuning value, and list the alternative laws' tunings for the same model.

Positions come from PyYAML's composer (``yaml.compose``: every node has ``start_mark`` and
``end_mark``). A ``tuning: auto`` is kept as ``auto``: with the new model it gives exactly the
values computed (the comment lists them), and the loop's ``tuner_options`` keep applying. A
tuning mapping gets the computed numbers, except for entries written ``auto`` (kept) and words
the tuning rule does not give (``error_reading: literal``, kept).

After writing, the proposal is validated (:func:`runtime.config.load_config`) and every *other*
loop's effective model and tuning is compared with the original: when the edited loop was the
anchor another loop merges from, that loop would silently inherit the new model, so its old
model and tuning are written into its own mapping ("pinned") and the check is repeated.

The original is never overwritten unless asked (:func:`write_over`), and then only after a
numbered backup ``CONFIG.bak``, ``CONFIG.bak.1``, ... has been written and the new text has
validated in a temporary file beside the original (so relative paths resolve the same way);
the replacement is atomic (``os.replace``).
"""

from __future__ import annotations

import difflib
import json
import math
import os
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

__all__ = ["Proposal", "ProposalError", "backup_path", "edit_loop", "flow", "make_proposal",
           "write_over"]


class ProposalError(ValueError):
    """The configuration cannot be edited automatically (the message says what to do)."""


def number(v: float) -> str:
    """A float as YAML text that reads back as a float (6 significant digits)."""
    if not math.isfinite(v):
        raise ProposalError(f"cannot write the non-finite number {v!r}")
    s = f"{v:.6g}"
    if not any(c in s for c in ".en"):
        s += ".0"
    return s


_WORD = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_YAML_WORDS = {"true", "false", "yes", "no", "on", "off", "y", "n", "null", "nan", "inf"}


def flow(value) -> str:
    """``value`` (a mapping, a number, a word) as one-line YAML flow text."""
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {flow(v)}" for k, v in value.items()) + "}"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return number(value)
    if isinstance(value, str):
        plain = _WORD.match(value) and value.lower() not in _YAML_WORDS
        return value if plain else json.dumps(value)
    raise ProposalError(f"cannot write {value!r} in a proposal")


@dataclass
class _Edit:
    start: int
    end: int
    text: str


@dataclass
class Proposal:
    """The proposed text of ``source`` (the config file) and what was done to it."""

    source: str
    original: str
    text: str
    loop: str
    pinned: list[str] = field(default_factory=list)
    path: str | None = None           # where it was written
    config: object | None = None      # the validated proposal (runtime.config.Config)

    def diff(self, tofile: str | None = None) -> str:
        return "".join(difflib.unified_diff(
            self.original.splitlines(True), self.text.splitlines(True),
            fromfile=self.source, tofile=tofile or self.path or f"{self.source} (proposed)"))


# --------------------------------------------------------------------- text positions
def _span_end(n: Node) -> int:
    """End index of the text of ``n`` (a block collection ends at its last value's end, not
    at the next token, so trailing comments and blank lines are not included)."""
    if isinstance(n, MappingNode) and not n.flow_style and n.value:
        return _span_end(n.value[-1][1])
    if isinstance(n, SequenceNode) and not n.flow_style and n.value:
        return _span_end(n.value[-1])
    return n.end_mark.index


_ALIAS = re.compile(r"[ \t]*\*[^\s,\]}#]+")
_ANCHOR = re.compile(r"&[^\s,\]}]+[ \t]+")


def _colon(text: str, key: ScalarNode) -> int:
    i = key.end_mark.index
    j = text.index(":", i)
    if text[i:j].strip():
        raise ProposalError(f"unexpected text between key {key.value!r} and its ':'")
    return j


def _value_span(text: str, key: ScalarNode, value: Node) -> tuple[int, int, str]:
    """``(start, end, anchor)``: where the value of ``key`` is written (``start`` right after
    the colon) and the anchor (``&name ``) it carries, to keep in front of a replacement."""
    colon = _colon(text, key)
    if value.start_mark.index < key.end_mark.index:          # an alias: *name
        m = _ALIAS.match(text, colon + 1)
        if not m:
            raise ProposalError(f"cannot find the alias after {key.value!r}")
        return colon + 1, m.end(), ""
    start, end = value.start_mark.index, _span_end(value)
    if end <= colon:                                          # nothing written (null)
        return colon + 1, colon + 1, ""
    m = _ANCHOR.match(text, start)
    return colon + 1, end, m.group(0) if m else ""


def _line_start(text: str, i: int) -> int:
    return text.rfind("\n", 0, i) + 1


def _line_end(text: str, i: int) -> int:
    j = text.find("\n", i)
    return len(text) if j < 0 else j


def _find(mapping: MappingNode, key: str):
    for k, v in mapping.value:
        if isinstance(k, ScalarNode) and k.tag != "tag:yaml.org,2002:merge" and k.value == key:
            return k, v
    return None


def _comment_lines(lines: list[str], indent: int) -> str:
    pad = " " * indent
    return "".join(f"{pad}# {ln}".rstrip() + "\n" for ln in lines)


def _loop_node(text: str, file: str, loop: str) -> tuple[MappingNode, ScalarNode, Node]:
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError as exc:
        raise ProposalError(f"{file}: cannot parse: {exc}") from None
    if not isinstance(root, MappingNode):
        raise ProposalError(f"{file}: not a mapping")
    hit = _find(root, "loops")
    if hit is None:
        raise ProposalError(f"{file}: no 'loops' section")
    lkey, loops = hit
    if loops.tag == "!include" or not isinstance(loops, MappingNode):
        raise ProposalError(f"{file}: 'loops' is not written in this file (an !include?): "
                            f"edit the file that holds loop {loop!r} by hand")
    hit = _find(loops, loop)
    if hit is None:
        raise ProposalError(f"{file}: loop {loop!r} is not written in this file (it comes "
                            f"from an include or a merge): edit it by hand")
    key, node = hit
    if node.start_mark.index < key.end_mark.index:
        raise ProposalError(f"{file}: loop {loop!r} is an alias of another loop (*name): give "
                            f"it its own mapping to commission it separately")
    if not isinstance(node, MappingNode):
        raise ProposalError(f"{file}: loop {loop!r} is not a mapping")
    return loops, key, node


def _loop_edits(text: str, file: str, loop: str, values: dict[str, str],
                comments: dict[str, list[str]]) -> list[_Edit]:
    """Edits setting ``loop``'s keys (``values``: key -> flow text) in ``text``, with comment
    lines (``comments``: key -> lines) above each key; in a flow-style loop, above the loop."""
    loops, lkey, node = _loop_node(text, file, loop)
    edits: list[_Edit] = []
    if not node.value:
        raise ProposalError(f"{file}: loop {loop!r} is empty")
    if not node.flow_style:
        indent = node.value[0][0].start_mark.column
        last_key, last_val = node.value[-1]
        append_at = _line_end(text, _value_span(text, last_key, last_val)[1])
        for k, ftext in values.items():
            hit = _find(node, k)
            lines = _comment_lines(comments.get(k, []), indent)
            if hit is not None:
                kn, vn = hit
                start, end, anchor = _value_span(text, kn, vn)
                tail = _line_end(text, end)
                if text[end:tail].strip().startswith("#"):   # a comment about the old value
                    end = tail
                edits.append(_Edit(start, end, " " + anchor + ftext))
                if lines:
                    ls = _line_start(text, kn.start_mark.index)
                    edits.append(_Edit(ls, ls, lines))
            else:
                body = lines + " " * indent + f"{k}: {ftext}\n"
                if append_at < len(text):
                    edits.append(_Edit(append_at + 1, append_at + 1, body))
                else:
                    edits.append(_Edit(append_at, append_at, "\n" + body))
    else:
        close = node.end_mark.index - 1
        if text[close] != "}":
            raise ProposalError(f"{file}: cannot find the end of loop {loop!r}")
        for k, ftext in values.items():
            hit = _find(node, k)
            if hit is not None:
                kn, vn = hit
                start, end, anchor = _value_span(text, kn, vn)
                edits.append(_Edit(start, end, " " + anchor + ftext))
            else:
                edits.append(_Edit(close, close, f", {k}: {ftext}"))
        lines = [ln for k in values for ln in comments.get(k, [])]
        if lines and not loops.flow_style:
            ls = _line_start(text, lkey.start_mark.index)
            edits.append(_Edit(ls, ls, _comment_lines(lines, lkey.start_mark.column)))
    return edits


def _apply(text: str, edits: list[_Edit]) -> str:
    # from the end, so earlier indices stay valid; inserts at one index keep their order
    order = sorted(range(len(edits)), key=lambda i: (edits[i].start, i), reverse=True)
    for i in order:
        e = edits[i]
        text = text[:e.start] + e.text + text[e.end:]
    return text


def _effective(cfg) -> dict[str, tuple]:
    return {n: (s.model, dict(s.tuning)) for n, s in cfg.loops.items()}


# ------------------------------------------------------------------------------ public
def make_proposal(cfg, loop: str, model, tuning, *, dest: str | os.PathLike,
                  model_comments: list[str] = (), tuning_comments: list[str] = ()
                  ) -> Proposal:
    """Write the proposal for ``loop`` of the validated config ``cfg`` to ``dest`` and
    validate it.

    Args:
        model: the new :class:`runtime.models.ProcessModel`.
        tuning: the new tuning parameters (``{name: value}``) computed for the loop's law;
            merged into the loop's tuning as the module docstring says.
        model_comments, tuning_comments: comment lines (without ``#``) above the model and
            the tuning (with ``tuning: auto``, all of them above the model).

    Returns the :class:`Proposal` with ``config`` the validated result. Raises
    :class:`ProposalError` when the text cannot be edited or other loops would change,
    :class:`runtime.config.ConfigError` when the written proposal does not validate (the
    file is left for inspection).
    """
    from runtime.config import load_config

    source = cfg.doc.file
    spec = cfg.loops[loop]
    mark = cfg.doc.mark(("loops", loop), key=True)
    if mark is not None and Path(mark.file).resolve() != Path(source).resolve():
        raise ProposalError(f"loop {loop!r} is written in {mark.file}, an included file: the "
                            f"proposal edits {source} only; set its model and tuning there by "
                            f"hand (values below)")
    original = Path(source).read_text(encoding="utf-8")
    values = {"model": flow({"kind": model.kind, "gain": float(model.gain),
                             "tau": float(model.tau), "dead_time": float(model.dead_time)})}
    old_tuning = spec.schema.tuning
    if isinstance(old_tuning, dict):
        new = {}
        for k, v in old_tuning.items():
            new[k] = v if v == "auto" or k not in tuning else tuning[k]
        for k, v in tuning.items():
            new.setdefault(k, v)
        values["tuning"] = flow(new)
    comments = {"model": list(model_comments), "tuning": list(tuning_comments)}
    if "tuning" not in values and tuning_comments:
        # tuning: auto stays; its comment goes above the model with the rest
        comments["model"] += list(tuning_comments)
    edits = _loop_edits(original, source, loop, values, comments)
    text = _apply(original, edits)
    dest = Path(dest)
    prop = Proposal(source, original, text, loop, path=str(dest))
    before = _effective(cfg)
    for attempt in range(2):
        dest.write_text(prop.text, encoding="utf-8")
        new_cfg = load_config(dest)
        after = _effective(new_cfg)
        changed = [n for n in before if n != loop and after.get(n) != before[n]]
        if not changed:
            prop.config = new_cfg
            return prop
        if attempt == 1:
            raise ProposalError(f"the proposal would also change loop(s) {', '.join(changed)} "
                                f"(they share YAML anchors with {loop}); edit by hand")
        for n in changed:
            s = cfg.loops[n].schema
            pin = {"model": flow({"kind": s.model.kind, "gain": float(s.model.gain),
                                  "tau": float(s.model.tau),
                                  "dead_time": float(s.model.dead_time)}),
                   "tuning": flow(s.tuning if isinstance(s.tuning, dict) else s.tuning)}
            edits += _loop_edits(original, source, n, pin, {"model": [
                f"pinned by smcrt bumptest: {n} merged these from {loop}, whose model changed"]})
            prop.pinned.append(n)
        prop.text = _apply(original, edits)
    raise AssertionError("unreachable")


def edit_loop(text: str, file: str, loop: str, values: dict) -> str:
    """``text`` (of ``file``) with ``loop``'s keys set to ``values`` (key -> plain data, written
    as one-line flow YAML; a key replaces the loop's key whole), everything else as written
    (``smcrt apply`` of a fragment)."""
    return _apply(text, _loop_edits(text, file, loop, {k: flow(v) for k, v in values.items()},
                                    {}))


def backup_path(path: str | os.PathLike) -> Path:
    """The first of ``PATH.bak``, ``PATH.bak.1``, ``PATH.bak.2``, ... that does not exist."""
    p = Path(path)
    cand = p.with_name(p.name + ".bak")
    i = 0
    while cand.exists():
        i += 1
        cand = p.with_name(f"{p.name}.bak.{i}")
    return cand


def write_over(prop: Proposal, path: str | os.PathLike) -> Path:
    """Replace the config ``path`` by ``prop.text``: the new text is validated in a temporary
    file beside it first (``ConfigError`` leaves the config untouched), a numbered backup of
    the current file is made, then the file is replaced atomically. Returns the backup."""
    from runtime.config import load_config

    p = Path(path)
    tmp = p.with_name(f".{p.name}.bumptest.tmp")
    try:
        tmp.write_text(prop.text, encoding="utf-8")
        load_config(tmp)
        bak = backup_path(p)
        shutil.copy2(p, bak)
        os.replace(tmp, p)
    finally:
        if tmp.exists():
            tmp.unlink()
    return bak
