"""HTML primitives shared by the report page and the rich display of results in Jupyter: escaped text, tables
of nested values, numbers as people read them. Text is escaped unless it is ``Markup`` built here."""

import html
import json

import numpy as np


class Markup(str):
    """Markup built by this module (already escaped)."""


def escape(text) -> str:
    return html.escape(str(text), quote=True)


def number(v) -> str:
    """A value as a person reads it: integers whole, floats to 4 significant digits."""
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.4g}"
    return str(v)


def table_of(header, body, show_header: bool = True) -> str:
    """A table of ``body`` (rows of cells) under ``header``; numeric cells right-aligned."""
    head = "<tr>" + "".join(f"<th>{escape(h)}</th>" for h in header) + "</tr>" if show_header else ""
    cells = "".join("<tr>" + "".join(f"<td class='n'>{escape(c)}</td>" if _numeric(c) else
                                      f"<td>{c if isinstance(c, Markup) else escape(c)}</td>" for c in row) + "</tr>"
                    for row in body)
    return f"<table>{head}{cells}</table>"


def table(values: dict) -> str:
    """Name-value rows; nested dicts (and lists of dicts) become nested tables."""
    return table_of(["", ""], [[k, _cell(v)] for k, v in values.items()], show_header=False)


def captioned_table(caption: str, values: dict) -> str:
    """A compact captioned table (the rich display of results in Jupyter)."""
    return f"<table><caption style='text-align:left'><b>{escape(caption)}</b></caption>" + table(values)[7:]


def _cell(v):
    if isinstance(v, dict):
        return Markup(table(v)) if len(v) <= 24 else f"{len(v)} entries"
    if isinstance(v, list):
        if len(v) > 12:
            return f"{len(v)} values"
        if v and all(isinstance(x, dict) for x in v):
            return Markup("".join(table(x) for x in v))
        return ", ".join(str(_cell(x)) if not isinstance(x, (dict, list)) else json.dumps(x) for x in v)
    return number(v)


def _numeric(c) -> bool:
    try:
        float(str(c).replace(" ", ""))
        return True
    except ValueError:
        return False
