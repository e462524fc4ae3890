"""Pipeline files (``pipelines/*.yaml``): parsing, validation and ``${...}`` templates.

The format is documented in ``pipelines/README.md``. In short::

    rtd_pipeline: 1
    description: what the pipeline is for
    sources: {dir: ../raw}                  # one sub-folder per sequence (relative to the dataset)
    axes:                                   # variants: named lists of values, or a matrix
      direction:
        - {id: forward, flag: "", suffix: ""}
        - {id: reverse, flag: --reverse, suffix: -rev}
    stages:
      track:
        foreach: [sequence, direction]      # default [sequence]; [] runs once for the dataset
        cmd: rtd track ${seqdir} --iters ${params.iters} ${direction.flag} --force
        params: {iters: 5}
        inputs: [${seqdir}/frames.parquet]
        outputs: [${seqdir}/tracks/x${direction.suffix}]
        resources: {cpus: 1, gpus: 0}

Every error names the file, the stage and the key.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from robotrack_data.pipeline.errors import PipelineError

FORMAT_VERSION = 1
SEQUENCE = "sequence"
# names bound by the sequence axis
SEQUENCE_NAMES = ("seq", "source", "seqdir")
BUILTIN_NAMES = ("data", "params", "all", *SEQUENCE_NAMES)
_TEMPLATE_RE = re.compile(r"\$\{([^{}]*)\}")
_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_-]*$")
_ID_RE = re.compile(r"^[A-Za-z0-9_.+-]+$")
_TOP_KEYS = {"rtd_pipeline", "extends", "name", "description", "sources", "axes", "stages"}
_STAGE_KEYS = {"description", "foreach", "cmd", "params", "inputs", "outputs", "resources", "env", "optional"}
_SOURCE_KEYS = {"dir", "list", "require"}
_RESOURCE_KEYS = {"cpus", "gpus"}

Scalar = str | int | float | bool


@dataclass(frozen=True)
class Resources:
    """What one instance of a stage needs (the Ray executor requests it; the local one runs ``--jobs`` at once)."""

    cpus: float = 1.0
    gpus: float = 0.0


@dataclass(frozen=True)
class AxisValue:
    """One value of an axis: its ``id`` (used in instance names) and its fields (``${axis.field}``)."""

    id: str
    fields: Mapping[str, Scalar]
    scalar: Scalar | None = None  # set when the yaml value was a plain scalar (``${axis}`` renders it)


@dataclass(frozen=True)
class Axis:
    name: str
    values: tuple[AxisValue, ...]


@dataclass(frozen=True)
class Sources:
    """Where the sequences come from: every sub-folder of ``dir``, or an explicit ``list`` name -> folder."""

    dir: str | None = None
    entries: Mapping[str, str] = field(default_factory=dict)
    require: tuple[str, ...] = ()


@dataclass(frozen=True)
class StageSpec:
    name: str
    cmd: str
    foreach: tuple[str, ...]
    params: Mapping[str, Any]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    resources: Resources
    env: Mapping[str, str]
    description: str = ""
    optional: tuple[tuple[str, str], ...] = ()  # (path, args): when path exists, args join the command, path the inputs

    @property
    def per_sequence(self) -> bool:
        return SEQUENCE in self.foreach


@dataclass(frozen=True)
class Pipeline:
    path: Path
    name: str
    description: str
    sources: Sources
    axes: Mapping[str, Axis]
    stages: tuple[StageSpec, ...]

    def stage(self, name: str) -> StageSpec:
        for s in self.stages:
            if s.name == name:
                return s
        raise PipelineError(f"{self.path}: no stage {name!r} (stages: {', '.join(s.name for s in self.stages)})")


# -- templates ------------------------------------------------------------------------------------------------


def references(text: str) -> list[str]:
    """The ``${...}`` expressions of a template string, in order."""
    return [m.strip() for m in _TEMPLATE_RE.findall(text)]


def format_value(value: Any) -> str:
    """How a value appears in a command line or path: booleans lower-case, lists comma-joined."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return ",".join(format_value(v) for v in value)
    if value is None:
        return ""
    return str(value)


def lookup(expr: str, context: Mapping[str, Any]) -> Any:
    """Resolve a dotted expression (``seq``, ``params.iters``, ``variant.mode``) in ``context``."""
    parts = expr.split(".")
    value: Any = context
    for i, part in enumerate(parts):
        if isinstance(value, AxisValue):
            value = {"id": value.id, **value.fields}
        if not isinstance(value, Mapping) or part not in value:
            where = ".".join(parts[:i]) or "the template"
            raise KeyError(f"${{{expr}}}: {where} has no {part!r}")
        value = value[part]
    if isinstance(value, AxisValue):
        if value.scalar is None:
            raise KeyError(f"${{{expr}}}: a mapping value; name one of its fields ({', '.join(value.fields)})")
        return value.scalar
    return value


def render(text: str, context: Mapping[str, Any]) -> Any:
    """Substitute every ``${...}`` of ``text``; a string that is exactly one reference keeps the value's type."""
    match = _TEMPLATE_RE.fullmatch(text.strip()) if isinstance(text, str) else None
    if match:
        return lookup(match.group(1).strip(), context)
    return _TEMPLATE_RE.sub(lambda m: format_value(lookup(m.group(1).strip(), context)), text)


# -- loading --------------------------------------------------------------------------------------------------


class _Where:
    """Builds error messages that name the file, the stage and the key."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def error(self, message: str, *, stage: str | None = None, key: str | None = None) -> PipelineError:
        where = [str(self.path)]
        if stage is not None:
            where.append(f"stage {stage!r}")
        if key is not None:
            where.append(f"key {key!r}")
        return PipelineError(f"{': '.join(where)}: {message}")


def _is_scalar(value: Any) -> bool:
    return isinstance(value, (str, int, float, bool)) and value is not None


def _axis(name: str, doc: Any, where: _Where) -> Axis:
    key = f"axes.{name}"
    if isinstance(doc, Mapping):
        unknown = set(doc) - {"matrix", "id"}
        if unknown or "matrix" not in doc:
            raise where.error("an axis is a list of values, or a mapping with 'matrix' (and an 'id' template)", key=key)
        matrix = doc["matrix"]
        if not isinstance(matrix, Mapping) or not matrix:
            raise where.error("'matrix' must map field names to lists of values", key=f"{key}.matrix")
        for field_name, options in matrix.items():
            if not isinstance(options, list) or not options or not all(_is_scalar(o) for o in options):
                raise where.error("must be a non-empty list of scalars", key=f"{key}.matrix.{field_name}")
        id_template = doc.get("id", "-".join(f"${{{k}}}" for k in matrix))
        if not isinstance(id_template, str):
            raise where.error("must be a template string", key=f"{key}.id")
        items: list[Any] = []
        for combo in itertools.product(*matrix.values()):
            fields = dict(zip(matrix, combo, strict=True))
            try:
                fields["id"] = render(id_template, fields)
            except KeyError as err:
                raise where.error(f"unknown field in the id template: {err.args[0]}", key=f"{key}.id") from err
            items.append(fields)
    elif isinstance(doc, list) and doc:
        items = doc
    else:
        raise where.error("an axis is a non-empty list of values, or a mapping with 'matrix'", key=key)
    values = []
    for i, item in enumerate(items):
        if _is_scalar(item):
            values.append(AxisValue(id=format_value(item), fields={}, scalar=item))
        elif isinstance(item, Mapping):
            if "id" not in item or not _is_scalar(item["id"]):
                raise where.error("a mapping value needs an 'id' (a scalar)", key=f"{key}[{i}]")
            bad = [k for k, v in item.items() if not _is_scalar(v) and v is not None]
            if bad:
                raise where.error(f"fields must be scalars: {bad}", key=f"{key}[{i}]")
            fields = {k: ("" if v is None else v) for k, v in item.items() if k != "id"}
            values.append(AxisValue(id=format_value(item["id"]), fields=fields))
        else:
            raise where.error("values are scalars or mappings", key=f"{key}[{i}]")
    ids = [v.id for v in values]
    for v in ids:
        if not _ID_RE.match(v):
            raise where.error(f"value id {v!r} may use only letters, digits and _ . + -", key=key)
    if len(set(ids)) != len(ids):
        raise where.error(f"value ids repeat: {ids}", key=key)
    return Axis(name, tuple(values))


def _sources(doc: Any, where: _Where) -> Sources:
    if doc is None:
        return Sources(dir="sources")
    if isinstance(doc, str):
        return Sources(dir=doc)
    if not isinstance(doc, Mapping):
        raise where.error("a folder (string) or a mapping with 'dir' or 'list'", key="sources")
    unknown = set(doc) - _SOURCE_KEYS
    if unknown:
        raise where.error(f"unknown keys {sorted(unknown)} (known: {sorted(_SOURCE_KEYS)})", key="sources")
    if ("dir" in doc) == ("list" in doc):
        raise where.error("give exactly one of 'dir' (one sub-folder per sequence) or 'list'", key="sources")
    require = doc.get("require", [])
    if not isinstance(require, list) or not all(isinstance(r, str) for r in require):
        raise where.error("a list of names each sequence folder must hold", key="sources.require")
    for r in require:
        for ref in references(r):
            if ref != "seq":
                raise where.error(f"only ${{seq}} may appear here, not ${{{ref}}}", key="sources.require")
    if "dir" in doc:
        if not isinstance(doc["dir"], str):
            raise where.error("a folder path", key="sources.dir")
        return Sources(dir=doc["dir"], require=tuple(require))
    entries = doc["list"]
    if not isinstance(entries, Mapping) or not entries:
        raise where.error("a mapping sequence name -> folder", key="sources.list")
    for name, folder in entries.items():
        if not isinstance(name, str) or not _ID_RE.match(name) or not isinstance(folder, str):
            raise where.error(f"bad entry {name!r}: {folder!r}", key="sources.list")
    return Sources(entries=dict(entries), require=tuple(require))


def _string_list(doc: Any, where: _Where, stage: str, key: str) -> tuple[str, ...]:
    if doc is None:
        return ()
    if isinstance(doc, str):
        doc = [doc]
    if not isinstance(doc, list) or not all(isinstance(x, str) and x for x in doc):
        raise where.error("must be a list of paths (strings)", stage=stage, key=key)
    return tuple(doc)


def _check_refs(
    texts: list[str],
    where: _Where,
    stage: str,
    key: str,
    *,
    axes: Mapping[str, Axis],
    bound: set[str],
    params: Mapping[str, Any] | None,
    gather: bool,
) -> None:
    """Every ``${...}`` names something that exists; unbound axes only where gathering is allowed."""
    for text in texts:
        for ref in references(text):
            parts = ref.split(".")
            head = parts[0]
            if head == "all":
                if len(parts) < 2 or (parts[1] not in axes and parts[1] not in (SEQUENCE, "seq")):
                    raise where.error(f"${{{ref}}}: use ${{all.seq}} or ${{all.AXIS.FIELD}}", stage=stage, key=key)
                continue
            if head == "params":
                if params is None:
                    raise where.error(f"${{{ref}}}: params are not available here", stage=stage, key=key)
                if len(parts) < 2 or parts[1] not in params:
                    raise where.error(
                        f"${{{ref}}}: no such parameter (params: {', '.join(params) or 'none'})", stage=stage, key=key
                    )
                continue
            if head == "data":
                continue
            axis = SEQUENCE if head in SEQUENCE_NAMES else head
            if axis != SEQUENCE and axis not in axes:
                known = ", ".join([*BUILTIN_NAMES, *axes])
                raise where.error(f"${{{ref}}}: unknown name {head!r} (known: {known})", stage=stage, key=key)
            if axis not in bound and not gather:
                raise where.error(
                    f"${{{ref}}}: the stage does not run per {axis!r}; add it to 'foreach' "
                    f"(or use ${{all.{head if axis == SEQUENCE else axis + '.FIELD'}}})",
                    stage=stage,
                    key=key,
                )


def _stage(name: str, doc: Any, where: _Where, axes: Mapping[str, Axis]) -> StageSpec:
    if not _NAME_RE.match(name):
        raise where.error("stage names use letters, digits, _ and -", stage=name)
    if not isinstance(doc, Mapping):
        raise where.error("a stage is a mapping (cmd, inputs, outputs, ...)", stage=name)
    unknown = set(doc) - _STAGE_KEYS
    if unknown:
        raise where.error(f"unknown keys {sorted(unknown)} (known: {sorted(_STAGE_KEYS)})", stage=name)
    cmd = doc.get("cmd")
    if not isinstance(cmd, str) or not cmd.strip():
        raise where.error("required: the command line (a string)", stage=name, key="cmd")
    foreach = doc.get("foreach", [SEQUENCE])
    if isinstance(foreach, str):
        foreach = [foreach]
    if not isinstance(foreach, list) or not all(isinstance(a, str) for a in foreach):
        raise where.error("a list of axes ('sequence' and names under 'axes')", stage=name, key="foreach")
    for a in foreach:
        if a != SEQUENCE and a not in axes:
            raise where.error(f"unknown axis {a!r} (known: {', '.join([SEQUENCE, *axes])})", stage=name, key="foreach")
    if len(set(foreach)) != len(foreach):
        raise where.error("an axis is listed twice", stage=name, key="foreach")
    params = doc.get("params") or {}
    if not isinstance(params, Mapping) or not all(isinstance(k, str) for k in params):
        raise where.error("a mapping of parameter names to values", stage=name, key="params")
    for k, v in params.items():
        if not (_is_scalar(v) or (isinstance(v, list) and all(_is_scalar(x) for x in v))):
            raise where.error("parameter values are scalars or lists of scalars", stage=name, key=f"params.{k}")
    inputs = _string_list(doc.get("inputs"), where, name, "inputs")
    outputs = _string_list(doc.get("outputs"), where, name, "outputs")
    if not outputs:
        raise where.error("required: at least one output path (how rtd knows what a stage wrote)", stage=name)
    resources = doc.get("resources") or {}
    if not isinstance(resources, Mapping) or set(resources) - _RESOURCE_KEYS:
        raise where.error(f"a mapping with {sorted(_RESOURCE_KEYS)}", stage=name, key="resources")
    for k, v in resources.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0:
            raise where.error("a number >= 0", stage=name, key=f"resources.{k}")
    env = doc.get("env") or {}
    if not isinstance(env, Mapping) or not all(isinstance(k, str) and _is_scalar(v) for k, v in env.items()):
        raise where.error("a mapping of variable names to strings", stage=name, key="env")
    bound = set(foreach)
    common: dict[str, Any] = {"axes": axes, "bound": bound}
    param_strings = [x for v in params.values() for x in (v if isinstance(v, list) else [v]) if isinstance(x, str)]
    _check_refs(param_strings, where, name, "params", params=None, gather=False, **common)
    _check_refs([cmd], where, name, "cmd", params=params, gather=False, **common)
    _check_refs([str(v) for v in env.values()], where, name, "env", params=params, gather=False, **common)
    _check_refs(list(inputs), where, name, "inputs", params=params, gather=True, **common)
    _check_refs(list(outputs), where, name, "outputs", params=params, gather=False, **common)
    optional = _optional(doc.get("optional"), where, name)
    for k, (path, args) in enumerate(optional):
        _check_refs([path], where, name, f"optional[{k}].path", params=params, gather=False, **common)
        _check_refs([args], where, name, f"optional[{k}].args", params=params, gather=False, **common)
    description = doc.get("description", "")
    return StageSpec(
        name=name,
        cmd=cmd.strip(),
        foreach=tuple(foreach),
        params=dict(params),
        inputs=inputs,
        outputs=outputs,
        resources=Resources(cpus=float(resources.get("cpus", 1)), gpus=float(resources.get("gpus", 0))),
        env={k: format_value(v) for k, v in env.items()},
        description=str(description),
        optional=optional,
    )


def _optional(doc: Any, where: _Where, stage: str) -> tuple[tuple[str, str], ...]:
    """``optional``: a list of ``{path, args}``, inputs that a stage uses when they exist."""
    if doc is None:
        return ()
    entries = doc if isinstance(doc, list) else None
    if entries is None or not all(
        isinstance(e, Mapping) and set(e) == {"path", "args"} and all(isinstance(e[k], str) and e[k] for k in e)
        for e in entries
    ):
        raise where.error("a list of {path: PATH, args: 'ARGS'} (used when PATH exists)", stage=stage, key="optional")
    return tuple((e["path"], e["args"]) for e in entries)


def parse_pipeline(doc: Any, path: str | Path) -> Pipeline:
    """Validate a parsed YAML document as a pipeline (``path`` only names it in errors)."""
    path = Path(path)
    where = _Where(path)
    if not isinstance(doc, Mapping):
        raise where.error("a pipeline file is a YAML mapping (rtd_pipeline, sources, axes, stages)")
    unknown = set(doc) - _TOP_KEYS
    if unknown:
        raise where.error(f"unknown top-level keys {sorted(unknown)} (known: {sorted(_TOP_KEYS)})")
    version = doc.get("rtd_pipeline")
    if version != FORMAT_VERSION:
        raise where.error(f"this rtd reads format {FORMAT_VERSION}; the file says {version!r}", key="rtd_pipeline")
    axes_doc = doc.get("axes") or {}
    if not isinstance(axes_doc, Mapping):
        raise where.error("a mapping of axis names to values", key="axes")
    axes = {}
    for name, axis_doc in axes_doc.items():
        if not isinstance(name, str) or not _NAME_RE.match(name) or name in (*BUILTIN_NAMES, SEQUENCE):
            raise where.error(f"bad or reserved axis name {name!r}", key="axes")
        axes[name] = _axis(name, axis_doc, where)
    stages_doc = doc.get("stages")
    if not isinstance(stages_doc, Mapping) or not stages_doc:
        raise where.error("required: a mapping of stage names to stages", key="stages")
    stages = tuple(_stage(str(name), stage_doc, where, axes) for name, stage_doc in stages_doc.items())
    return Pipeline(
        path=path,
        name=str(doc.get("name") or path.stem),
        description=str(doc.get("description", "")),
        sources=_sources(doc.get("sources"), where),
        axes=axes,
        stages=stages,
    )


def _merge(base: Any, override: Any) -> Any:
    """``override`` on top of ``base``: mappings merge key by key (recursively), anything else is replaced."""
    if isinstance(base, Mapping) and isinstance(override, Mapping):
        out = dict(base)
        for k, v in override.items():
            out[k] = _merge(base[k], v) if k in base else v
        return out
    return override


def _yaml_reason(err: Exception) -> str:
    """A YAML error on one line: ``line L, column C: <problem> (<context>)``."""
    mark = getattr(err, "problem_mark", None)
    problem = getattr(err, "problem", None) or str(err).splitlines()[0]
    context = getattr(err, "context", None)
    where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
    return " ".join(f"{where}{problem}{f' ({context})' if context else ''}".split())


def _read_doc(path: Path, chain: tuple[Path, ...] = ()) -> Any:
    import yaml

    if not path.is_file():
        raise PipelineError(f"{chain[-1] if chain else path}: no such pipeline file {path}")
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise PipelineError(f"{path}: not valid YAML: {_yaml_reason(err)}") from err
    if isinstance(doc, Mapping) and "extends" in doc:
        base_name = doc["extends"]
        if not isinstance(base_name, str):
            raise PipelineError(f"{path}: key 'extends': the path of another pipeline file")
        base_path = (path.parent / base_name).resolve()
        if base_path in chain or base_path == path.resolve():
            raise PipelineError(f"{path}: key 'extends': {base_name} extends itself")
        base = _read_doc(base_path, (*chain, path.resolve()))
        doc = _merge(base, {k: v for k, v in doc.items() if k != "extends"})
        if isinstance(doc, dict) and "extends" in doc:
            del doc["extends"]
        if isinstance(doc, dict) and isinstance(doc.get("stages"), dict):  # `NAME: null` drops an inherited stage
            doc["stages"] = {k: v for k, v in doc["stages"].items() if v is not None}
    return doc


def load_pipeline(path: str | Path) -> Pipeline:
    """Read and validate a pipeline YAML file (with ``extends: BASE.yaml``, on top of its base)."""
    path = Path(path)
    if not path.is_file():
        raise PipelineError(f"{path}: no such pipeline file")
    return parse_pipeline(_read_doc(path), path)
