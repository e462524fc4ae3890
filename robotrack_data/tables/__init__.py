"""Parquet tables with versioned schemas (``schemas/*.json``), validated on write and on read."""

from robotrack_data.tables.parquet import (
    build_table,
    column_matrices,
    column_vectors,
    read_table,
    validate_table,
    write_table,
)
from robotrack_data.tables.schema import Column, TableSchema, available_schemas, load_schema, parse_schema

__all__ = [
    "Column",
    "TableSchema",
    "available_schemas",
    "build_table",
    "column_matrices",
    "column_vectors",
    "load_schema",
    "parse_schema",
    "read_table",
    "validate_table",
    "write_table",
]
