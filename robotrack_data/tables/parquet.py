"""Parquet tables validated against their versioned schema on write and on read.

Matrices are stored as fixed-size lists of 16 float64 in row-major order, in a column named after
the transform (``T_cam_base``); fixed-size vectors (``float64[8]``) likewise. Use
:func:`column_matrices` / :func:`column_vectors` to get them back as ``(N, 4, 4)`` / ``(N, k)`` arrays.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from robotrack_data.atomic import atomic_path
from robotrack_data.errors import SchemaError
from robotrack_data.tables.schema import Column, TableSchema, load_schema


def _to_arrow(col: Column, values: Any) -> pa.Array:
    typ = col.arrow_type
    if isinstance(values, pa.Array | pa.ChunkedArray):
        arr = values.combine_chunks() if isinstance(values, pa.ChunkedArray) else values
        return arr.cast(typ)
    if pa.types.is_fixed_size_list(typ):
        size = typ.list_size
        flat = np.asarray(values, dtype=np.float64 if col.is_float else None)
        if flat.ndim < 1:
            raise SchemaError(f"column {col.name!r}: expected an array of rows, got a scalar")
        rows = flat.shape[0]
        flat = flat.reshape(rows, -1) if rows else flat.reshape(0, size)
        if flat.shape[1] != size:
            raise SchemaError(
                f"column {col.name!r}: each row needs {size} values ({col.type}), got shape {np.shape(values)}"
            )
        inner = pa.array(flat.reshape(-1), type=typ.value_type)
        return pa.FixedSizeListArray.from_arrays(inner, size)
    try:
        return pa.array(values, type=typ)
    except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, ValueError) as err:
        raise SchemaError(f"column {col.name!r}: cannot store values as {col.type}: {err}") from err


def _check_finite(col: Column, arr: pa.Array) -> None:
    if not (col.is_float and col.finite):
        return
    values = arr
    while pa.types.is_list(values.type) or pa.types.is_fixed_size_list(values.type):
        values = values.flatten()
    data = values.to_numpy(zero_copy_only=False)
    if not np.all(np.isfinite(data[~np.isnan(data)] if col.nullable else data)):
        raise SchemaError(f"column {col.name!r} holds NaN or infinite values")


def validate_table(table: pa.Table, schema: TableSchema, *, source: str = "table") -> pa.Table:
    """Check ``table`` against ``schema`` (columns, types, nulls, finiteness, primary key).

    Returns the table with the schema's metadata attached. Raises :class:`SchemaError` naming
    ``source`` and the first problem found.
    """
    expected = schema.column_names
    got = table.column_names
    missing = [c for c in expected if c not in got]
    extra = [c for c in got if c not in expected]
    if missing or extra:
        raise SchemaError(
            f"{source}: does not match schema {schema.name} {schema.version}"
            + (f"; missing columns {missing}" if missing else "")
            + (f"; unexpected columns {extra}" if extra else "")
        )
    table = table.select(expected)
    for col in schema.columns:
        arr = table.column(col.name)
        if not arr.type.equals(col.arrow_type):
            raise SchemaError(f"{source}: column {col.name!r} has type {arr.type}, schema says {col.type}")
        if not col.nullable and arr.null_count:
            raise SchemaError(f"{source}: column {col.name!r} has {arr.null_count} missing values")
        _check_finite(col, arr.combine_chunks() if table.num_rows else pa.array([], col.arrow_type))
    if schema.primary_key and table.num_rows:
        keys = table.select(list(schema.primary_key))
        if keys.group_by(list(schema.primary_key)).aggregate([]).num_rows != table.num_rows:
            raise SchemaError(f"{source}: primary key {list(schema.primary_key)} is not unique")
    return table.cast(schema.arrow_schema())


def build_table(schema_name: str, columns: Mapping[str, Any]) -> pa.Table:
    """Build a validated Arrow table from ``{column: values}``.

    ``transform`` columns take ``(N, 4, 4)`` arrays, ``float64[k]`` columns ``(N, k)`` arrays,
    variable-length list columns a sequence of sequences.
    """
    schema = load_schema(schema_name)
    unknown = [name for name in columns if name not in schema.column_names]
    if unknown:
        raise SchemaError(f"table {schema_name}: unexpected columns {unknown}")
    missing = [name for name in schema.column_names if name not in columns]
    if missing:
        raise SchemaError(f"table {schema_name}: missing columns {missing}")
    arrays = [_to_arrow(col, columns[col.name]) for col in schema.columns]
    lengths = {len(a) for a in arrays}
    if len(lengths) > 1:
        sizes = {c.name: len(a) for c, a in zip(schema.columns, arrays, strict=True)}
        raise SchemaError(f"table {schema_name}: columns differ in length {sizes}")
    table = pa.Table.from_arrays(arrays, names=schema.column_names)
    return validate_table(table, schema, source=f"table {schema_name}")


def write_table(
    path: str | os.PathLike[str], schema_name: str, columns: Mapping[str, Any] | pa.Table, *, replace: bool = True
) -> Path:
    """Validate and write a parquet table atomically (zstd; ``replace``: as :func:`~robotrack_data.atomic.atomic_path`).
    Returns the path written."""
    if isinstance(columns, pa.Table):
        table = validate_table(columns, load_schema(schema_name), source=f"table {schema_name}")
    else:
        table = build_table(schema_name, columns)
    final = Path(path)
    with atomic_path(final, replace=replace) as tmp:
        pq.write_table(table, tmp, compression="zstd")
    return final


def read_table(path: str | os.PathLike[str], schema_name: str) -> pa.Table:
    """Read a parquet table and validate it against ``schemas/<schema_name>.json``."""
    path = Path(path)
    if not path.is_file():
        raise SchemaError(f"{path}: no such table")
    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as err:
        raise SchemaError(f"{path}: not a readable parquet file ({err})") from err
    schema = load_schema(schema_name)
    meta = table.schema.metadata or {}
    name = meta.get(b"rtd_schema", b"").decode()
    version = meta.get(b"rtd_schema_version", b"").decode()
    if name != schema.name:
        raise SchemaError(f"{path}: written as table {name or '(unknown)'!r}, expected {schema.name!r}")
    try:
        major, minor, _ = (int(x) for x in version.split("."))
    except ValueError as err:
        raise SchemaError(f"{path}: bad schema version {version!r}") from err
    if major != schema.major_minor[0] or minor > schema.major_minor[1]:
        raise SchemaError(f"{path}: schema {name} {version} is not readable by this rtd (knows {schema.version})")
    if minor < schema.major_minor[1]:
        table = _add_later_columns(table, schema, (major, minor))
    return validate_table(table, schema, source=str(path))


def _add_later_columns(table: pa.Table, schema: TableSchema, version: tuple[int, int]) -> pa.Table:
    """Null columns for the (nullable) columns that a file of an older minor ``version`` predates."""
    for col in schema.columns:
        if col.since is None or col.name in table.column_names:
            continue
        if tuple(int(x) for x in col.since.split(".")[:2]) > version:
            field = pa.field(col.name, col.arrow_type, nullable=True)
            table = table.append_column(field, pa.nulls(table.num_rows, col.arrow_type))
    return table


def column_vectors(table: pa.Table, name: str) -> np.ndarray:
    """A fixed-size list column as an ``(N, k)`` array (copy)."""
    arr = table.column(name).combine_chunks()
    if not pa.types.is_fixed_size_list(arr.type):
        raise SchemaError(f"column {name!r} is {arr.type}, not a fixed-size list")
    size = arr.type.list_size
    values: np.ndarray = pc.list_flatten(arr).to_numpy(zero_copy_only=False)
    return values.reshape(len(arr), size).copy()


def column_matrices(table: pa.Table, name: str) -> np.ndarray:
    """A ``transform`` column as ``(N, 4, 4)`` float64 (row-major storage)."""
    return column_vectors(table, name).reshape(-1, 4, 4)
