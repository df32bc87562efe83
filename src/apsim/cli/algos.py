"""``apsim algos [show NAME]``: the algorithms the plugins provide, and each one's settings."""

from __future__ import annotations

import json
import types
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import typer
from pydantic import BaseModel, ValidationError
from pydantic.fields import FieldInfo
from pydantic_core import to_jsonable_python
from rich.console import Console
from rich.table import Table
from rich.text import Text

from apsim.cli.errors import reported_errors

_BOUNDS = (  # (attribute of pydantic's constraint metadata, symbol), in the order they are printed
    ("gt", ">"),
    ("ge", ">="),
    ("lt", "<"),
    ("le", "<="),
    ("multiple_of", "multiple of"),
    ("min_length", "length >="),
    ("max_length", "length <="),
)


def type_label(annotation: Any) -> str:
    """A field's type as a reader writes it: ``int``, ``float | None``, ``list[int]``, and a
    ``Literal['a', 'b']`` as its choices, ``a | b``."""
    if annotation is type(None):
        return "None"
    if annotation is Ellipsis:
        return "..."
    origin, args = get_origin(annotation), get_args(annotation)
    if origin is Annotated:
        return type_label(args[0])
    if origin is Literal:
        return " | ".join(str(a) for a in args)
    if origin in (Union, types.UnionType):
        return " | ".join(type_label(a) for a in args)
    if origin is not None:
        name = getattr(origin, "__name__", str(origin))
        return f"{name}[{', '.join(type_label(a) for a in args)}]" if args else name
    if isinstance(annotation, type):
        return annotation.__name__
    return str(annotation).replace("typing.", "")


def value_label(value: Any) -> str:
    """A value as ``--set key=VALUE`` accepts it: a bare string, otherwise JSON."""
    return value if isinstance(value, str) else json.dumps(to_jsonable_python(value))


def default_label(field: FieldInfo) -> str:
    if field.is_required():
        return "(required)"
    return value_label(field.get_default(call_default_factory=True))


def constraints_label(field: FieldInfo) -> str:
    """The field's bounds, e.g. ``>= 0, <= 1`` (empty without any)."""
    parts = []
    for item in field.metadata:  # annotated_types' Gt(gt=0), Le(le=1), ... objects
        for attribute, symbol in _BOUNDS:
            if getattr(item, attribute, None) is not None:
                parts.append(f"{symbol} {value_label(getattr(item, attribute))}")
    return ", ".join(parts)


def field_rows(config: type[BaseModel]) -> list[dict[str, str]]:
    """One row per field of ``config``: name, type, default (as the run's ``config.json`` records
    it), constraints, description."""
    try:
        defaults = config().model_dump(mode="json")
    except ValidationError:  # a field without a default: show each default on its own
        defaults = {}
    return [
        {
            "name": name,
            "type": type_label(field.annotation),
            "default": value_label(defaults[name]) if name in defaults else default_label(field),
            "constraints": constraints_label(field),
            "description": " ".join((field.description or "").split()),
        }
        for name, field in config.model_fields.items()
    ]


def add_commands(app: typer.Typer, ctx) -> None:
    group = typer.Typer(
        help="List discovered algorithms: name, kind, package and summary (show NAME: one algorithm's settings).",
        invoke_without_command=True,
    )
    app.add_typer(group, name="algos")

    @group.callback()
    def algos_command(
        context: typer.Context,
        as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
    ) -> None:
        """List discovered algorithms: name, kind, package and summary."""
        if context.invoked_subcommand is not None:
            return
        specs = ctx.algorithms.specs()
        if as_json:
            rows = [{"name": s.name, "kind": s.kind, "package": s.package, "version": s.version, "summary": s.summary} for s in specs]
            print(json.dumps(rows, indent=2))
            return
        table = Table(title="apsim algorithms")
        for column in ("name", "kind", "package", "summary"):
            table.add_column(column)
        for s in specs:
            table.add_row(s.name, s.kind, f"{s.package} {s.version}".strip(), Text(s.summary))
        Console().print(table)

    @group.command("show")
    def show_command(
        context: typer.Context,
        name: str = typer.Argument(..., help="The algorithm's name (see apsim algos)."),
        as_json: bool = typer.Option(False, "--json", help="Print the config's JSON schema instead of a table."),
    ) -> None:
        """One algorithm: its kind, package, summary and every setting (type, default, bounds, meaning)."""
        with reported_errors():
            spec = ctx.algorithms.get(name)
            if as_json or (context.parent is not None and context.parent.params.get("as_json")):
                document = {
                    "name": spec.name, "kind": spec.kind, "package": spec.package, "version": spec.version,
                    "summary": spec.summary, "requires": list(spec.requires),
                    "config_schema": spec.config.model_json_schema(),
                }
                print(json.dumps(document, indent=2))
                return
            print(f"{spec.name} ({spec.kind}), from {f'{spec.package} {spec.version}'.strip()}")
            print(spec.summary)
            if spec.requires:
                print(f"requires: {', '.join(spec.requires)}")
            rows = field_rows(spec.config)
            if not rows:
                print("no settings")
                return
            columns = ["name", "type", "default", "constraints", "description"]
            if not any(row["constraints"] for row in rows):
                columns.remove("constraints")
            table = Table(title=f"settings of {spec.name} ({spec.config.__name__})", title_justify="left")
            for column in columns:
                table.add_column(column, no_wrap=column != "description", overflow="fold")
            for row in rows:
                table.add_row(*(Text(row[c]) for c in columns))  # Text: "[mg/dL]" is not rich markup
            Console().print(table)
