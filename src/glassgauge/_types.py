"""Type aliases shared across the package.

``JSONValue`` is what :func:`json.loads` can return and :func:`json.dumps`
can write without a custom encoder; ``JSONDict`` is a JSON object, the type of
every ``to_dict`` that writes a manifest or report entry.
"""

from __future__ import annotations

from typing import TypeAlias

__all__ = ["JSONDict", "JSONValue"]

#: A JSON value: null, a boolean, a number, a string, an array or an object.
JSONValue: TypeAlias = bool | int | float | str | list["JSONValue"] | dict[str, "JSONValue"] | None
#: A JSON object.
JSONDict: TypeAlias = dict[str, JSONValue]
