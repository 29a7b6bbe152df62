"""The lookup shared by the scale tables: an entry by name, or the entry itself."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def lookup(table: Mapping[str, Any], name: Any, what: str) -> Any:
    """``table[name]``; an entry of the table's own type is returned as it is.

    Raises:
        ValueError: ``name`` is not in ``table``; the message says ``what`` it should name and the
            choices.
    """
    kinds = tuple({type(v) for v in table.values()})
    if isinstance(name, kinds):
        return name
    if name not in table:
        raise ValueError(f"unknown {what} {name!r}; expected one of {list(table)}")
    return table[name]
