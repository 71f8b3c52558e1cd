"""The tracks.parquet schema, read from ``schemas/tracks.schema.json`` (the one source of truth).

The JSON file lists the columns in order with a small type language
(``"int64"``, ``{"list": T}``, ``{"fixed_size_list": T, "size": n}``) and the
required schema-metadata keys; this module turns it into a ``pyarrow.Schema``.
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path
from typing import Any

import pyarrow as pa

from mvhmr_logs.errors import ConfigError

# mvhmr_logs/schemas links to the repository's schemas/ and is installed with the package.
SCHEMA_FILE = Path(__file__).resolve().parents[1] / "schemas" / "tracks.schema.json"

_PRIMITIVES = {
    "int32": pa.int32(),
    "int64": pa.int64(),
    "float32": pa.float32(),
    "float64": pa.float64(),
    "string": pa.string(),
    "bool": pa.bool_(),
}


def arrow_type(spec: Any) -> pa.DataType:
    """The arrow type of one column ``type`` entry of the schema file."""
    if isinstance(spec, str):
        if spec not in _PRIMITIVES:
            raise ConfigError(f"{SCHEMA_FILE}: unknown column type {spec!r}")
        return _PRIMITIVES[spec]
    if "fixed_size_list" in spec:
        item = pa.field("item", arrow_type(spec["fixed_size_list"]), nullable=False)
        return pa.list_(item, int(spec["size"]))
    if "list" in spec:
        return pa.list_(pa.field("item", arrow_type(spec["list"]), nullable=False))
    raise ConfigError(f"{SCHEMA_FILE}: cannot read column type {spec!r}")


@lru_cache(maxsize=4)
def schema_spec(path: Path = SCHEMA_FILE) -> dict[str, Any]:
    """The parsed schema file."""
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError as error:
        raise ConfigError(f"schema file missing: {path}") from error


def tracks_schema(path: Path = SCHEMA_FILE) -> pa.Schema:
    """The arrow schema of tracks.parquet, without metadata (all columns non-nullable)."""
    spec = schema_spec(path)
    return pa.schema([pa.field(c["name"], arrow_type(c["type"]), nullable=False) for c in spec["columns"]])


def metadata_keys(path: Path = SCHEMA_FILE) -> tuple[str, ...]:
    """The schema-metadata keys every tracks.parquet carries (values are JSON strings)."""
    return tuple(schema_spec(path)["metadata_keys"])


def coco17_names(path: Path = SCHEMA_FILE) -> tuple[str, ...]:
    """The 17 COCO joint names that ``joint_names`` must always include."""
    return tuple(schema_spec(path)["coco17_joint_names"])


def traces_schema(loss_terms: tuple[str, ...], path: Path = SCHEMA_FILE) -> pa.Schema:
    """The arrow schema of traces.parquet for the given loss terms (key columns first)."""
    spec = schema_spec(path)["traces"]
    fields = [pa.field(c["name"], arrow_type(c["type"]), nullable=False) for c in spec["key_columns"]]
    loss_type = arrow_type(spec["loss_column_type"])
    fields += [pa.field(name, loss_type, nullable=False) for name in loss_terms]
    return pa.schema(fields)
