"""Parsing user documents (scenario, experiment and cohort files, YAML or TOML) into plain data, with limits.

YAML is read with ``yaml.safe_load``'s semantics (no tags that build Python objects, merge
keys ``<<`` allowed), plus three limits that a scenario or experiment file never comes near:

- **aliases**: at most :data:`MAX_ALIASES` alias references (``*name``) in a document, and
  at most :data:`MAX_NODES` values and :data:`MAX_CHARS` characters of scalar text once
  every alias is expanded (a "billion laughs" file has few aliases but expands to 10⁹
  values; 100 aliases of a 1 MB string would be 100 MB in every record that copies it).
  A recursive alias (a collection that contains itself) is refused. Aliases to collections
  stay allowed below these limits, so a file may still share a block of hyperparameters
  with ``&defaults`` and ``<<: *defaults``.
- **depth**: collections nested at most :data:`MAX_DEPTH` levels deep.
- **duplicate keys**: a key given twice in one mapping is an error naming the key and both
  lines (``safe_load`` keeps the last value silently). Keys merged with ``<<`` may be
  overridden, as YAML specifies.

The limits are checked on the parser's event stream, before any node is built, so a hostile
document costs one pass of libyaml's C parser (the pure-Python parser when PyYAML has no
libyaml). TOML is parsed with :mod:`tomllib`, which refuses duplicate keys itself; the depth
and size limits are applied to the result.
"""

from __future__ import annotations

import tomllib
from typing import Any

import yaml

MAX_ALIASES = 100
MAX_DEPTH = 50
MAX_NODES = 100_000
MAX_CHARS = 4 << 20

_SafeBase = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_MERGE_TAG = "tag:yaml.org,2002:merge"


class DocumentError(ValueError):
    """A document that parses but breaks one of the limits, or repeats a key."""


class _Loader(_SafeBase):  # type: ignore[misc, valid-type]
    """``yaml.SafeLoader`` (libyaml-backed when available) that refuses duplicate keys."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        if isinstance(node, yaml.MappingNode):
            first_line: dict[Any, int] = {}
            for key_node, _ in node.value:
                if key_node.tag == _MERGE_TAG:
                    continue
                key = self.construct_object(key_node, deep=True)
                line = key_node.start_mark.line + 1
                try:
                    first = first_line.get(key)
                except TypeError:  # an unhashable key; the base constructor explains it
                    continue
                if first is not None:
                    raise DocumentError(f"duplicate key {key!r} on line {line} (first given on line {first})")
                first_line[key] = line
        return super().construct_mapping(node, deep=deep)



def _check_yaml_events(text: str) -> None:
    """Refuse ``text`` if it is nested too deeply, uses too many aliases or expands too far."""
    depth = nodes = chars = aliases = 0
    expanded: dict[str, tuple[int, int]] = {}  # anchor -> (values, scalar characters) it stands for
    open_collections: list[tuple[str | None, int, int]] = []  # (anchor, nodes and chars before it)
    for event in yaml.parse(text, Loader=_Loader):
        if isinstance(event, yaml.AliasEvent):
            aliases += 1
            if aliases > MAX_ALIASES:
                raise DocumentError(f"more than {MAX_ALIASES} aliases (*name); apsim reads at most {MAX_ALIASES}")
            if any(anchor == event.anchor for anchor, _, _ in open_collections):
                line = event.start_mark.line + 1
                raise DocumentError(f"alias *{event.anchor} on line {line} refers to a collection containing it")
            more_nodes, more_chars = expanded.get(event.anchor, (1, 0))
            nodes, chars = nodes + more_nodes, chars + more_chars
        elif isinstance(event, yaml.ScalarEvent):
            nodes, chars = nodes + 1, chars + len(event.value)
            if event.anchor:
                expanded[event.anchor] = (1, len(event.value))
        elif isinstance(event, yaml.CollectionStartEvent):
            depth += 1
            if depth > MAX_DEPTH:
                raise DocumentError(f"nested more than {MAX_DEPTH} levels deep (line {event.start_mark.line + 1})")
            open_collections.append((event.anchor, nodes, chars))
            nodes += 1
        elif isinstance(event, yaml.CollectionEndEvent):
            depth -= 1
            anchor, nodes_before, chars_before = open_collections.pop()
            if anchor:
                expanded[anchor] = (nodes - nodes_before, chars - chars_before)
        if nodes > MAX_NODES or chars > MAX_CHARS:
            expanding = " with aliases expanded" if aliases else ""
            what = f"{MAX_NODES} values" if nodes > MAX_NODES else f"{MAX_CHARS} characters of text"
            raise DocumentError(f"more than {what}{expanding}; apsim reads at most {what}")


def _check_tree(data: Any) -> None:
    """Depth and size limits on parsed data (for TOML, whose parser has none of its own)."""
    stack = [(data, 0)]
    nodes = 0
    while stack:
        value, depth = stack.pop()
        nodes += 1
        if nodes > MAX_NODES:
            raise DocumentError(f"more than {MAX_NODES} values; apsim reads at most {MAX_NODES}")
        if isinstance(value, dict | list):
            if depth >= MAX_DEPTH:
                raise DocumentError(f"nested more than {MAX_DEPTH} levels deep")
            children = value.values() if isinstance(value, dict) else value
            stack.extend((child, depth + 1) for child in children)


def parse_yaml(text: str) -> Any:
    """The data of one YAML document (``safe_load`` semantics, with the limits above)."""
    _check_yaml_events(text)
    return yaml.load(text, Loader=_Loader)  # noqa: S506 - _Loader is a SafeLoader


def parse_toml(text: str) -> dict[str, Any]:
    """The data of a TOML document, with the depth and size limits above."""
    data = tomllib.loads(text)
    _check_tree(data)
    return data
