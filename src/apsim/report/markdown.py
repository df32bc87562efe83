"""Markdown helpers shared by the report's tables: data shown as literal text."""

from __future__ import annotations

_MARKDOWN_SPECIAL = str.maketrans({c: "\\" + c for c in "\\`*_{}[]()#+!|~"} | {"<": "&lt;", ">": "&gt;", "&": "&amp;"})


def md_escape(text: object) -> str:
    """``text`` as literal Markdown text: no emphasis, links, table cells or HTML from data."""
    return " ".join(str(text).split()).translate(_MARKDOWN_SPECIAL)
