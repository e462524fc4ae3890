"""Versioned table schemas (the JSON files in ``schemas/``) and their validation.

One file per table, ``schemas/<name>.json``::

    {"name": "truth", "version": "1.0.0", "description": "...",
     "primary_key": ["frame_index"],
     "columns": [{"name": "frame_index", "type": "int64", "unit": null, "description": "..."},
                 {"name": "T_cam_base", "type": "transform", "description": "..."}]}

Column types: ``int64 int32 int16 uint8 float64 float32 bool string`` (scalars), ``transform`` (a 4x4
homogeneous matrix stored as a fixed-size list of 16 float64, row-major), ``float64[N]`` (fixed-size
list of N), ``float64[]`` / ``string[]`` / ``int64[]`` (variable-length lists). Optional column keys:
``nullable`` (default false), ``finite`` (floats only, default true: NaN/inf rejected),
``unit`` (SI unit of the stored values, e.g. ``"m"``, ``"rad"``, ``"ns"``, ``"px"``), ``since`` (the
schema version that added the column; it must then be nullable).

Versions follow semver: a reader accepts files with the same major version and a minor version not
newer than its own schema. Minor versions only add nullable columns (``since``): a file of an older minor
version is read with the columns it predates filled with nulls.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Any

import pyarrow as pa

from robotrack_data.errors import SchemaError

_SCALARS: dict[str, pa.DataType] = {
    "int64": pa.int64(),
    "int32": pa.int32(),
    "int16": pa.int16(),
    "uint8": pa.uint8(),
    "float64": pa.float64(),
    "float32": pa.float32(),
    "bool": pa.bool_(),
    "string": pa.string(),
}
_LIST_RE = re.compile(r"^(?P<item>[a-z0-9]+)\[(?P<size>\d*)\]$")
_VERSION_RE = re.compile(r"^(\d+)\.(\d+)\.(\d+)$")


def arrow_type(type_name: str) -> pa.DataType:
    """Arrow type for a schema column type string (see module docstring)."""
    if type_name == "transform":
        return pa.list_(pa.float64(), 16)
    if type_name in _SCALARS:
        return _SCALARS[type_name]
    match = _LIST_RE.match(type_name)
    if match and match["item"] in _SCALARS:
        item = _SCALARS[match["item"]]
        return pa.list_(item, int(match["size"])) if match["size"] else pa.list_(item)
    raise SchemaError(f"unknown column type {type_name!r}")


@dataclass(frozen=True)
class Column:
    """One column of a table schema."""

    name: str
    type: str
    description: str
    unit: str | None = None
    nullable: bool = False
    finite: bool = True
    since: str | None = None

    @property
    def arrow_type(self) -> pa.DataType:
        return arrow_type(self.type)

    @property
    def is_float(self) -> bool:
        return self.type == "transform" or self.type.startswith("float")


@dataclass(frozen=True)
class TableSchema:
    """A parsed ``schemas/<name>.json``."""

    name: str
    version: str
    description: str
    columns: tuple[Column, ...]
    primary_key: tuple[str, ...] = ()

    @property
    def major_minor(self) -> tuple[int, int]:
        major, minor, _ = _parse_version(self.version)
        return major, minor

    @property
    def column_names(self) -> list[str]:
        return [c.name for c in self.columns]

    def column(self, name: str) -> Column:
        for col in self.columns:
            if col.name == name:
                return col
        raise SchemaError(f"table {self.name!r} has no column {name!r}")

    def arrow_schema(self) -> pa.Schema:
        """Arrow schema with ``rtd_schema`` / ``rtd_schema_version`` in its metadata."""
        fields = [pa.field(c.name, c.arrow_type, nullable=c.nullable) for c in self.columns]
        return pa.schema(fields, metadata={"rtd_schema": self.name, "rtd_schema_version": self.version})


def _parse_version(text: str) -> tuple[int, int, int]:
    match = _VERSION_RE.match(text)
    if not match:
        raise SchemaError(f"bad schema version {text!r}; expected MAJOR.MINOR.PATCH")
    return int(match[1]), int(match[2]), int(match[3])


def parse_schema(doc: dict[str, Any]) -> TableSchema:
    """Build a :class:`TableSchema` from its JSON document, checking every field."""
    try:
        columns = tuple(
            Column(
                name=c["name"],
                type=c["type"],
                description=c["description"],
                unit=c.get("unit"),
                nullable=bool(c.get("nullable", False)),
                finite=bool(c.get("finite", True)),
                since=c.get("since"),
            )
            for c in doc["columns"]
        )
        schema = TableSchema(
            name=doc["name"],
            version=doc["version"],
            description=doc["description"],
            columns=columns,
            primary_key=tuple(doc.get("primary_key", ())),
        )
    except (KeyError, TypeError) as err:
        raise SchemaError(f"malformed schema document: missing or bad field {err}") from err
    _parse_version(schema.version)
    for col in columns:
        arrow_type(col.type)
        if col.since is not None:
            since = _parse_version(col.since)
            if not col.nullable:
                raise SchemaError(f"schema {schema.name!r}: column {col.name!r} added in {col.since} must be nullable")
            if since[0] != _parse_version(schema.version)[0] or since > _parse_version(schema.version):
                raise SchemaError(f"schema {schema.name!r}: column {col.name!r} since {col.since} is not in this major")
    names = schema.column_names
    if len(set(names)) != len(names):
        raise SchemaError(f"schema {schema.name!r} repeats a column name")
    for key in schema.primary_key:
        schema.column(key)
    return schema


def available_schemas() -> list[str]:
    """Names of the schemas shipped in ``schemas/``."""
    root = resources.files("robotrack_data.schemas")
    return sorted(p.name.removesuffix(".json") for p in root.iterdir() if p.is_file() and p.name.endswith(".json"))


@cache
def load_schema(name: str) -> TableSchema:
    """Load ``schemas/<name>.json`` (shipped with the package)."""
    path = resources.files("robotrack_data.schemas") / f"{name}.json"
    if not path.is_file():
        raise SchemaError(f"no schema named {name!r}; known: {', '.join(available_schemas())}")
    return parse_schema(json.loads(path.read_text()))
