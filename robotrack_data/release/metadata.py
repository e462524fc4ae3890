"""The metadata files of a release: ``datapackage.json`` (Frictionless), ``croissant.json`` (MLCommons Croissant
1.0), the dataset card ``README.md`` and ``CITATION.cff``.

Every builder takes a :class:`ReleaseContents` (what the release holds, with sizes and hashes) and returns a
document; nothing here touches the file system.

``datapackage.json`` passes the reference validator, frictionless-py (``frictionless validate datapackage.json``
with ``pip install "frictionless[parquet]"``), as it is. Two of its limits shape the document:

* its parquet reader reads through pyarrow, not a byte stream, so it counts no bytes: a parquet resource that
  declared ``bytes`` would fail ("byte-count ... actual is None"). Parquet resources declare ``hash`` only
  (which frictionless does not check there either); ``SHA256SUMS`` and ``rtd verify`` check every byte of them.
* it reads parquet through pandas, where an integer column with nulls comes as floats with NaN: such a
  column is declared ``number`` (``rtd:type`` keeps the integer type).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from robotrack_data.tables import Column, TableSchema, load_schema

CROISSANT_CONTEXT: dict[str, Any] = {
    "@language": "en",
    "@vocab": "https://schema.org/",
    "citeAs": "cr:citeAs",
    "column": "cr:column",
    "conformsTo": "dct:conformsTo",
    "cr": "http://mlcommons.org/croissant/",
    "rai": "http://mlcommons.org/croissant/RAI/",
    "data": {"@id": "cr:data", "@type": "@json"},
    "dataType": {"@id": "cr:dataType", "@type": "@vocab"},
    "dct": "http://purl.org/dc/terms/",
    "equivalentProperty": "cr:equivalentProperty",
    "examples": {"@id": "cr:examples", "@type": "@json"},
    "extract": "cr:extract",
    "field": "cr:field",
    "fileProperty": "cr:fileProperty",
    "fileObject": "cr:fileObject",
    "fileSet": "cr:fileSet",
    "format": "cr:format",
    "includes": "cr:includes",
    "isLiveDataset": "cr:isLiveDataset",
    "jsonPath": "cr:jsonPath",
    "key": "cr:key",
    "md5": "cr:md5",
    "parentField": "cr:parentField",
    "path": "cr:path",
    "recordSet": "cr:recordSet",
    "references": "cr:references",
    "regex": "cr:regex",
    "repeated": "cr:repeated",
    "replace": "cr:replace",
    "samplingRate": "cr:samplingRate",
    "sc": "https://schema.org/",
    "separator": "cr:separator",
    "source": "cr:source",
    "subField": "cr:subField",
    "transform": "cr:transform",
}
MEDIA_TYPES = {
    ".parquet": "application/vnd.apache.parquet",
    ".json": "application/json",
    ".mp4": "video/mp4",
    ".png": "image/png",
    ".csv": "text/csv",
    ".md": "text/markdown",
    ".tar.gz": "application/gzip",
    ".lock": "application/json",
}
CROISSANT_FORMATS = {".parquet": "application/x-parquet", ".tar.gz": "application/x-tar"}
# suffixes whose datapackage resources declare no ``bytes``: frictionless' reader of them counts none
UNCOUNTED_SUFFIXES = (".parquet",)
# the text and integer columns of rtd's CSV files (``rtd score DATASET``: static.csv, dynamic.csv, per_sequence.csv)
CSV_STRING_COLUMNS = frozenset({"sequence", "method", "direction", "axis"})
CSV_INTEGER_COLUMNS = frozenset({"n"})


@dataclass(frozen=True)
class FileEntry:
    """One file of the release (``path`` relative to it); an archive lists its ``members`` (paths inside it)."""

    path: str
    bytes: int
    sha256: str
    schema: str | None = None  # rtd table schema of a parquet table
    members: tuple[FileEntry, ...] = ()
    columns: tuple[str, ...] = ()  # a table's columns as the file has them (parquet: in order; CSV: its header)
    schema_version: str | None = None  # the rtd schema version a parquet table was written with


@dataclass(frozen=True)
class SequenceStats:
    name: str
    frames: int
    duration_s: float
    width: int
    height: int
    reference_valid: int | None
    tracks: tuple[str, ...]
    scores: Mapping[str, Mapping[str, Any]]  # run -> summary.json


@dataclass(frozen=True)
class ReleaseInfo:
    name: str  # a slug: lower case, digits, - _ .
    title: str
    version: str
    description: str
    license: str
    authors: tuple[str, ...]
    date: str  # YYYY-MM-DD
    created: str = ""  # ISO 8601 UTC time of the release (datapackage "created")
    url: str | None = None
    rtd_version: str = ""


@dataclass
class ReleaseContents:
    info: ReleaseInfo
    layout: str  # "archive" or "folders"
    files: list[FileEntry] = field(default_factory=list)
    sequences: list[SequenceStats] = field(default_factory=list)
    tables_md: str | None = None  # the dataset's scores/tables.md


def suffix(path: str) -> str:
    return ".tar.gz" if path.endswith(".tar.gz") else ("." + path.rsplit(".", 1)[-1] if "." in path else "")


def slug(text: str) -> str:
    return re.sub(r"[^a-z0-9._-]+", "-", text.lower()).strip("-") or "dataset"


# -- Frictionless --------------------------------------------------------------------------------------------


def _frictionless_type(type_name: str) -> str:
    # lists (transforms included) are "any": Frictionless' parquet reader yields them as numpy arrays, which its
    # "array" type rejects; rtd's own type is kept in "rtd:type"
    if type_name == "transform" or type_name.endswith("]"):
        return "any"
    if type_name.startswith(("int", "uint")):
        return "integer"
    if type_name.startswith("float"):
        return "number"
    return {"bool": "boolean", "string": "string"}.get(type_name, "any")


def _field(c: Column) -> dict[str, Any]:
    type_name = _frictionless_type(c.type)
    if type_name == "integer" and c.nullable:
        type_name = "number"  # pandas gives floats with NaN for an integer column with nulls
    f: dict[str, Any] = {"name": c.name, "type": type_name, "description": c.description}
    f["rtd:type"] = c.type
    if c.unit:
        f["rtd:unit"] = c.unit
    if c.type == "transform":
        f["description"] += " (4x4 homogeneous matrix, a list of 16 float64, row-major)"
    elif c.type.endswith("]"):
        f["description"] += f" (a list: {c.type})"
    elif type_name != _frictionless_type(c.type):
        f["description"] += f" ({c.type}; null cells read as NaN)"
    if not c.nullable:
        f["constraints"] = {"required": True}
    return f


def table_schema(schema: TableSchema, columns: tuple[str, ...] = (), version: str | None = None) -> dict[str, Any]:
    """A Frictionless Table Schema from an rtd schema (rtd's own type, unit and version kept as extra keys).

    ``columns``, ``version``: the file's own columns (in its order) and schema version, for a file of an older
    minor version that lacks columns added since; by default the schema's.
    """
    by_name = {c.name: c for c in schema.columns}
    names = columns or tuple(by_name)
    fields = [_field(by_name[n]) if n in by_name else {"name": n, "type": "any"} for n in names]
    # missingValues []: an empty string is a value (rtd marks missing values as nulls, never as "")
    doc: dict[str, Any] = {
        "fields": fields,
        "missingValues": [],
        "rtd:schema": schema.name,
        "rtd:schema_version": version or schema.version,
    }
    if schema.primary_key and set(schema.primary_key) <= set(names):
        doc["primaryKey"] = list(schema.primary_key)
    return doc


def csv_schema(columns: tuple[str, ...]) -> dict[str, Any]:
    """A Frictionless Table Schema for a CSV file with the header ``columns``.

    The columns of rtd's score CSVs are typed, any other is "any": frictionless then never guesses a type from
    the first rows (a run named "5", sequences named "001" and "lab").
    """
    from robotrack_data.score.tables import DYNAMIC_FIELDS, PER_SEQUENCE_FIELDS, STATIC_FIELDS

    numbers = {*DYNAMIC_FIELDS, *PER_SEQUENCE_FIELDS, *STATIC_FIELDS} - CSV_STRING_COLUMNS - CSV_INTEGER_COLUMNS
    fields = []
    for name in columns:
        if name in CSV_STRING_COLUMNS:
            type_name = "string"
        elif name in CSV_INTEGER_COLUMNS:
            type_name = "integer"
        else:
            type_name = "number" if name in numbers else "any"
        fields.append({"name": name, "type": type_name})
    return {"fields": fields}  # missingValues: the default [""], as rtd's CSVs write a missing value


def datapackage(contents: ReleaseContents) -> dict[str, Any]:
    info = contents.info
    resources = []
    names: set[str] = set()
    for f in contents.files:
        name = slug(f.path.replace("/", "-").removesuffix(suffix(f.path)))
        while name in names:
            name += "_"
        names.add(name)
        res: dict[str, Any] = {
            "name": name,
            "path": f.path,
            "format": suffix(f.path).lstrip("."),
            "mediatype": MEDIA_TYPES.get(suffix(f.path), "application/octet-stream"),
            "bytes": f.bytes,
            "hash": f"sha256:{f.sha256}",
        }
        if suffix(f.path) in UNCOUNTED_SUFFIXES:
            del res["bytes"]  # SHA256SUMS has every byte (see the module docstring)
        if f.members:
            res["description"] = "the sequence's videos and plots; `tar xzf` it in sequences/ to complete the folder"
            res["rtd:members"] = [{"path": m.path, "bytes": m.bytes, "hash": f"sha256:{m.sha256}"} for m in f.members]
        if f.schema is not None:
            res["type"] = "table"
            res["schema"] = table_schema(load_schema(f.schema), f.columns, f.schema_version)
            res["rtd:schema"] = f.schema
        elif suffix(f.path) == ".csv" and f.columns:
            res["type"] = "table"
            res["schema"] = csv_schema(f.columns)
        resources.append(res)
    doc: dict[str, Any] = {
        "$schema": "https://datapackage.org/profiles/2.0/datapackage.json",
        "name": info.name,
        "title": info.title,
        "version": info.version,
        "description": info.description,
        "created": info.created or f"{info.date}T00:00:00Z",
        "licenses": [{"name": info.license}],
        "contributors": [{"title": a, "roles": ["author"]} for a in info.authors],
        "rtd:layout": contents.layout,
        "rtd:version": info.rtd_version,
        "rtd:checksums": "SHA256SUMS",
        "resources": resources,
    }
    if info.url:
        doc["homepage"] = info.url
    return doc


# -- Croissant -----------------------------------------------------------------------------------------------


def _croissant_type(type_name: str) -> str:
    base = type_name.split("[")[0]
    if type_name == "transform" or base.startswith("float"):
        return "sc:Float"
    if base.startswith(("int", "uint")):
        return "sc:Integer"
    return {"bool": "sc:Boolean", "string": "sc:Text"}.get(base, "sc:Text")


def croissant(contents: ReleaseContents, citation: str) -> dict[str, Any]:
    info = contents.info
    distribution: list[dict[str, Any]] = []
    for f in contents.files:
        distribution.append(
            {
                "@type": "cr:FileObject",
                "@id": f.path,
                "name": f.path,
                "contentUrl": f.path,
                "contentSize": f"{f.bytes} B",
                "encodingFormat": CROISSANT_FORMATS.get(suffix(f.path), MEDIA_TYPES.get(suffix(f.path), "")),
                "sha256": f.sha256,
            }
        )
    archives = [f.path for f in contents.files if f.members]
    members = [m.path for f in contents.files for m in f.members]
    videos = sorted({re.sub(r"^[^/]+/", "*/", m) for m in members if m.endswith(".mp4")})
    if videos:
        distribution.append(
            {
                "@type": "cr:FileSet",
                "@id": "videos",
                "name": "videos",
                "description": "the H.264 stereo videos, inside the per-sequence archives",
                "containedIn": [{"@id": a} for a in archives],
                "encodingFormat": "video/mp4",
                "includes": videos,
            }
        )
    record_sets = []
    schemas = sorted({f.schema for f in contents.files if f.schema is not None})
    for name in schemas:
        holders = [f for f in contents.files if f.schema == name]
        distribution.append(
            {
                "@type": "cr:FileSet",
                "@id": f"{name}-files",
                "name": f"{name}-files",
                "description": f"every {name} table of the release",
                "encodingFormat": "application/x-parquet",
                "includes": sorted({re.sub(r"^sequences/[^/]+/", "sequences/*/", f.path) for f in holders}),
            }
        )
        schema = load_schema(name)
        fields = []
        for c in schema.columns:
            fd: dict[str, Any] = {
                "@type": "cr:Field",
                "@id": f"{name}/{c.name}",
                "name": c.name,
                "description": c.description + (f" [{c.unit}]" if c.unit else ""),
                "dataType": _croissant_type(c.type),
                "source": {"fileSet": {"@id": f"{name}-files"}, "extract": {"column": c.name}},
            }
            if c.type == "transform" or c.type.endswith("]"):
                fd["repeated"] = True
            fields.append(fd)
        rs: dict[str, Any] = {
            "@type": "cr:RecordSet",
            "@id": name,
            "name": name,
            "description": schema.description,
            "field": fields,
        }
        if schema.primary_key:
            rs["key"] = [{"@id": f"{name}/{k}"} for k in schema.primary_key]
        record_sets.append(rs)
    doc: dict[str, Any] = {
        "@context": CROISSANT_CONTEXT,
        "@type": "sc:Dataset",
        "conformsTo": "http://mlcommons.org/croissant/1.0",
        "name": info.name,
        "description": info.description,
        "version": info.version,
        "license": info.license,
        "datePublished": info.date,
        "creator": [{"@type": "sc:Person", "name": a} for a in info.authors],
        "citeAs": citation,
        "keywords": ["robotics", "camera-to-robot pose", "marker-free tracking", "stereo", "AprilTag"],
        "distribution": distribution,
        "recordSet": record_sets,
    }
    if info.url:
        doc["url"] = info.url
    return doc


# -- dataset card and citation -------------------------------------------------------------------------------


def _size_category(frames: int) -> str:
    for limit, label in ((1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K"), (1_000_000, "100K<n<1M")):
        if frames < limit:
            return label
    return "n>1M"


def _fmt(value: Any, digits: int = 2) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def dataset_card(contents: ReleaseContents, citation_bibtex: str) -> str:
    """``README.md``: YAML front matter as on dataset hubs, then generated statistics tables."""
    import yaml

    info = contents.info
    seqs = contents.sequences
    total_frames = sum(s.frames for s in seqs)
    front = {
        "pretty_name": info.title,
        "license": info.license.lower(),
        "version": info.version,
        "tags": ["robotics", "camera-to-robot-pose", "marker-free-tracking", "stereo", "apriltag", "ros2"],
        "task_categories": ["robotics"],
        "size_categories": [_size_category(total_frames)],
    }
    lines = ["---", yaml.safe_dump(front, sort_keys=False).strip(), "---", "", f"# {info.title}", ""]
    if info.description:
        lines += [info.description, ""]
    lines += [
        f"Version {info.version}, released {info.date}, made with rtd {info.rtd_version}. "
        f"{len(seqs)} sequences, {total_frames} stereo frames, "
        f"{sum(s.duration_s for s in seqs):.1f} s of recording.",
        "",
        "## Sequences",
        "",
        "| sequence | frames | duration s | resolution | reference valid | tracks |",
        "|---|---|---|---|---|---|",
    ]
    for s in seqs:
        ref = "" if s.reference_valid is None else f"{s.reference_valid} / {s.frames}"
        tracks = ", ".join(s.tracks)
        lines.append(f"| {s.name} | {s.frames} | {s.duration_s:.1f} | {s.width}×{s.height} | {ref} | {tracks} |")
    lines.append(f"| **total** | {total_frames} | {sum(s.duration_s for s in seqs):.1f} | | | |")
    rows = []
    for s in seqs:
        for run, summary in sorted(s.scores.items()):
            d = (summary.get("dynamic") or {}).get("err_3d") or {}
            st = summary.get("static") or {}
            rows.append(
                f"| {s.name} | {run} | {summary.get('n_valid', '')} / {summary.get('n_frames', '')} | "
                f"{_fmt(d.get('mean_cm'))} | {_fmt(d.get('std_cm'))} | {_fmt(d.get('median_cm'))} | "
                f"{_fmt(d.get('max_cm'))} | {_fmt(st.get('trans_cm'))} | {_fmt(st.get('rot_deg'))} |"
            )
    if rows:
        lines += [
            "",
            "## Scores per sequence",
            "",
            "3D error of the tag position implied by each track against the AprilTag reference (cm), and the static "
            "endpoint error of the run's last frame (first for reverse runs).",
            "",
            "| sequence | run | valid / frames | mean cm | σ cm | median cm | max cm | endpoint cm | endpoint ° |",
            "|---|---|---|---|---|---|---|---|---|",
            *rows,
        ]
    if contents.tables_md:
        body = contents.tables_md.strip().splitlines()
        if body and body[0].startswith("# "):
            body = body[1:]
        lines += ["", "## Dataset tables (scores/tables.md)", "", *[re.sub(r"^(#+) ", r"#\1 ", x) for x in body]]
    layout = (
        "`sequences/<name>/` holds each sequence's tables and JSON, `sequences/<name>.tar.gz` its videos and plots "
        "(`tar xzf sequences/<name>.tar.gz -C sequences` completes the folder)"
        if contents.layout == "archive"
        else "`sequences/<name>/` (one folder per sequence)"
    )
    lines += [
        "",
        "## Layout",
        "",
        f"{layout}, each an rtd sequence folder: `video/{{left,right}}.mp4` (H.264), `frames.parquet`, "
        "`joints.parquet`, `frame_joints.parquet`, `calibration.parquet`, `tf.parquet`, `meta.json`, "
        "`reference.parquet`, `tracks/<run>/`, `scores/<run>/`. Tables follow the versioned schemas listed in "
        "`datapackage.json` (Frictionless) and `croissant.json` (Croissant 1.0). Transforms `T_a_b` map points in "
        "frame b into frame a; camera frames are OpenCV optical frames; SI units.",
        "",
        "Check a copy with `rtd verify .` (every sha256, every table against its schema, every video's frame "
        "count); `sha256sum -c SHA256SUMS` checks the files alone.",
        "",
        "## Citation",
        "",
        "```bibtex",
        citation_bibtex,
        "```",
        "",
    ]
    return "\n".join(lines)


def _cff_author(name: str) -> dict[str, str]:
    if "," in name:
        family, given = (x.strip() for x in name.split(",", 1))
        return {"family-names": family, "given-names": given}
    return {"name": name}


def citation_cff(info: ReleaseInfo) -> str:
    import yaml

    doc: dict[str, Any] = {
        "cff-version": "1.2.0",
        "message": "If you use this dataset, please cite it as below.",
        "type": "dataset",
        "title": info.title,
        "version": info.version,
        "date-released": info.date,
        "license": info.license,
        "authors": [_cff_author(a) for a in info.authors],
        "abstract": info.description or info.title,
        "keywords": ["robotics", "camera-to-robot pose", "marker-free tracking", "stereo"],
    }
    if info.url:
        doc["url"] = info.url
    text: str = yaml.safe_dump(doc, sort_keys=False, allow_unicode=True)
    return text


def citation_text(info: ReleaseInfo) -> str:
    authors = "; ".join(info.authors)
    return f"{authors} ({info.date[:4]}). {info.title} (version {info.version}) [Data set]."


def citation_bibtex(info: ReleaseInfo) -> str:
    key = slug(info.name).replace("-", "_").replace(".", "_") + "_" + info.version.replace(".", "_")
    authors = " and ".join(info.authors)
    fields = [f"  title = {{{info.title}}}", f"  author = {{{authors}}}", f"  year = {{{info.date[:4]}}}"]
    fields.append(f"  version = {{{info.version}}}")
    if info.url:
        fields.append(f"  url = {{{info.url}}}")
    return "@misc{" + key + ",\n" + ",\n".join(fields) + "\n}"
