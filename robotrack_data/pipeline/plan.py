"""From a pipeline and a dataset to a plan: every stage instance with its rendered command, paths and upstreams.

Paths are rendered relative to the dataset folder (``${data}`` is ``.``, ``${seqdir}`` is ``sequences/<seq>``,
``${source}`` the sequence's source folder relative to the dataset); stages run with the dataset folder as
their working directory. The lock therefore stays valid when the dataset and its sources move together.
"""

from __future__ import annotations

import bisect
import itertools
import os
import shlex
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path, PurePosixPath
from typing import Any

from robotrack_data.pipeline.errors import PipelineError
from robotrack_data.pipeline.spec import (
    SEQUENCE,
    SEQUENCE_NAMES,
    AxisValue,
    Pipeline,
    Resources,
    StageSpec,
    format_value,
    references,
    render,
)


@dataclass(frozen=True)
class SourceSequence:
    name: str
    folder: Path  # absolute


@dataclass(frozen=True)
class StageInstance:
    """One run of a stage: for one sequence and one value of each of its axes (or once for the dataset)."""

    id: str  # e.g. "track@robot_fast,adaptive-5it-full,reverse"; "tables" for a dataset stage
    stage: str
    keys: Mapping[str, str]  # axis -> value id ("sequence" -> sequence name)
    argv: tuple[str, ...]  # as written ("rtd ..."); see executors.resolve_argv
    params: Mapping[str, Any]
    env: Mapping[str, str]
    inputs: tuple[str, ...]  # POSIX paths relative to the dataset folder (or absolute)
    outputs: tuple[str, ...]
    resources: Resources
    upstream: tuple[str, ...] = ()

    @property
    def command(self) -> str:
        return shlex.join(self.argv)


@dataclass(frozen=True)
class Plan:
    pipeline: Pipeline
    data: Path  # absolute dataset folder
    sequences: tuple[SourceSequence, ...]
    instances: tuple[StageInstance, ...]  # in a topological order
    skipped_sources: tuple[tuple[str, str], ...] = ()  # (folder, why) of source folders that are not sequences
    by_id: Mapping[str, StageInstance] = field(default_factory=dict)


def abs_path(data: Path, path: str) -> Path:
    """A plan path (relative to the dataset folder, or absolute) as an absolute path, ``..`` folded."""
    return Path(os.path.normpath(Path(data) / path))


def _norm(path: str) -> str:
    p = os.path.normpath(path)
    return PurePosixPath(p).as_posix()


def find_sources(
    pipeline: Pipeline, data: Path, sources: Path | None = None
) -> tuple[list[SourceSequence], list[tuple[str, str]]]:
    """The pipeline's sequences: sub-folders of the sources folder (``--sources`` overrides it) or its list."""
    src = pipeline.sources
    skipped: list[tuple[str, str]] = []
    if sources is not None or src.dir is not None:
        root = Path(os.path.abspath(sources)) if sources is not None else abs_path(data, str(src.dir))
        if not root.is_dir():
            raise PipelineError(
                f"{pipeline.path}: the sources folder {root} does not exist (sources.dir is relative to the "
                "dataset folder; `sources` overrides it)",
                param="sources",
            )
        candidates = [(p.name, p) for p in sorted(root.iterdir()) if p.is_dir() and not p.name.startswith(".")]
    else:
        candidates = [(name, abs_path(data, folder)) for name, folder in src.entries.items()]
    found = []
    for name, folder in candidates:
        missing = [r for r in (render(r, {"seq": name}) for r in src.require) if not (folder / r).exists()]
        if missing:
            if src.dir is None and sources is None:
                raise PipelineError(f"{pipeline.path}: sources.list: {folder} lacks {', '.join(missing)}")
            skipped.append((str(folder), f"lacks {', '.join(missing)}"))
            continue
        found.append(SourceSequence(name, folder))
    if not found:
        raise PipelineError(f"{pipeline.path}: no sequences found in the sources ({len(skipped)} folders skipped)")
    return found, skipped


def _axis_values(
    pipeline: Pipeline, axis: str, sequences: Sequence[SourceSequence], data: Path
) -> list[dict[str, Any]]:
    """The template bindings of every value of ``axis``."""
    if axis == SEQUENCE:
        out = []
        for s in sequences:
            rel = os.path.relpath(s.folder, data)
            out.append({"seq": s.name, "source": PurePosixPath(Path(rel)).as_posix(), "seqdir": f"sequences/{s.name}"})
        return out
    return [{axis: v} for v in pipeline.axes[axis].values]


def _value_id(binding: Mapping[str, Any]) -> str:
    if "seq" in binding:
        return str(binding["seq"])
    (value,) = binding.values()
    assert isinstance(value, AxisValue)
    return value.id


def _all_values(pipeline: Pipeline, sequences: Sequence[SourceSequence]) -> dict[str, Any]:
    """``${all.seq}`` and ``${all.AXIS.FIELD}``: comma-joined values, in order, repeats dropped."""
    out: dict[str, Any] = {"seq": ",".join(s.name for s in sequences)}
    out[SEQUENCE] = out["seq"]
    for name, axis in pipeline.axes.items():
        fields: dict[str, list[str]] = {"id": []}
        for v in axis.values:
            fields["id"].append(v.id)
            for k, x in v.fields.items():
                fields.setdefault(k, []).append(format_value(x))
        out[name] = {k: ",".join(dict.fromkeys(x for x in vals if x)) for k, vals in fields.items()}
        if all(v.scalar is not None for v in axis.values):
            out[name] = {**out[name], "value": out[name]["id"]}
    return out


def _axes_of(text: str) -> set[str]:
    axes = set()
    for ref in references(text):
        head = ref.split(".")[0]
        if head in ("data", "params", "all"):
            continue
        axes.add(SEQUENCE if head in SEQUENCE_NAMES else head)
    return axes


def _render(stage: StageSpec, key: str, text: str, ctx: Mapping[str, Any]) -> Any:
    try:
        return render(text, ctx)
    except KeyError as err:
        raise PipelineError(f"{ctx['pipeline']}: stage {stage.name!r}: key {key!r}: {err.args[0]}") from err


def _expand_stage(
    pipeline: Pipeline, stage: StageSpec, sequences: Sequence[SourceSequence], data: Path
) -> list[StageInstance]:
    per_axis = {a: _axis_values(pipeline, a, sequences, data) for a in stage.foreach}
    all_values = _all_values(pipeline, sequences)
    instances = []
    for combo in itertools.product(*per_axis.values()):
        ctx: dict[str, Any] = {"data": ".", "all": all_values, "pipeline": pipeline.path}
        for binding in combo:
            ctx.update(binding)
        params = {}
        for k, v in stage.params.items():
            if isinstance(v, list):
                params[k] = [_render(stage, f"params.{k}", x, ctx) if isinstance(x, str) else x for x in v]
            else:
                params[k] = _render(stage, f"params.{k}", v, ctx) if isinstance(v, str) else v
        ctx["params"] = params
        argv = []
        for token in shlex.split(stage.cmd):
            value = format_value(_render(stage, "cmd", token, ctx))
            if value != "":
                argv.append(value)
        env = {k: format_value(_render(stage, f"env.{k}", v, ctx)) for k, v in stage.env.items()}
        inputs: list[str] = []
        for template in stage.inputs:
            gathered = sorted(_axes_of(template) - set(stage.foreach), key=lambda a: (a != SEQUENCE, a))
            for extra in itertools.product(*(_axis_values(pipeline, a, sequences, data) for a in gathered)):
                sub = dict(ctx)
                for binding in extra:
                    sub.update(binding)
                inputs.append(_norm(format_value(_render(stage, "inputs", template, sub))))
        for i, (path_t, args_t) in enumerate(stage.optional):  # used when present (e.g. a synthetic truth)
            path = _norm(format_value(_render(stage, f"optional[{i}].path", path_t, ctx)))
            if abs_path(data, path).exists():
                inputs.append(path)
                argv += [format_value(_render(stage, f"optional[{i}].args", t, ctx)) for t in shlex.split(args_t)]
        outputs = [_norm(format_value(_render(stage, "outputs", t, ctx))) for t in stage.outputs]
        keys = {a: _value_id(b) for a, b in zip(stage.foreach, combo, strict=True)}
        instance_id = stage.name + ("@" + ",".join(keys.values()) if keys else "")
        instances.append(
            StageInstance(
                id=instance_id,
                stage=stage.name,
                keys=keys,
                argv=tuple(argv),
                params=params,
                env=env,
                inputs=tuple(dict.fromkeys(inputs)),
                outputs=tuple(dict.fromkeys(outputs)),
                resources=stage.resources,
            )
        )
    return instances


class _PathIndex:
    """Which instance writes a path, a folder above it, or something inside it (sorted, bisected)."""

    def __init__(self) -> None:
        self.owner: dict[str, str] = {}
        self.sorted: list[str] = []

    def add(self, path: str, owner: str) -> None:
        self.owner[path] = owner
        bisect.insort(self.sorted, path)

    def related(self, path: str) -> list[str]:
        """Outputs equal to ``path``, above it, or inside it."""
        found = []
        parts = PurePosixPath(path).parts
        for i in range(1, len(parts) + 1):
            above = PurePosixPath(*parts[:i]).as_posix()
            if above in self.owner:
                found.append(above)
        prefix = path.rstrip("/") + "/"
        i = bisect.bisect_left(self.sorted, prefix)
        while i < len(self.sorted) and self.sorted[i].startswith(prefix):
            found.append(self.sorted[i])
            i += 1
        return found


def _link(instances: list[StageInstance], pipeline: Pipeline) -> list[StageInstance]:
    """Upstreams from paths (an input at, inside or around another instance's output); topological order."""
    index = _PathIndex()
    for inst in instances:
        for out in inst.outputs:
            for other in index.related(out):
                if index.owner[other] != inst.id:
                    raise PipelineError(f"{pipeline.path}: {inst.id} and {index.owner[other]} both write {out}")
            index.add(out, inst.id)
    linked = {}
    for inst in instances:
        ups: list[str] = []
        for path in inst.inputs:
            for out in index.related(path):
                owner = index.owner[out]
                if owner == inst.id:
                    raise PipelineError(f"{pipeline.path}: {inst.id} reads its own output {path}")
                if owner not in ups:
                    ups.append(owner)
        linked[inst.id] = replace(inst, upstream=tuple(ups))
    order: list[StageInstance] = []
    state: dict[str, int] = {}

    def visit(node: str, trail: list[str]) -> None:
        if state.get(node) == 2:
            return
        if state.get(node) == 1:
            cycle = [*trail[trail.index(node) :], node]
            raise PipelineError(f"{pipeline.path}: the stages form a cycle: {' -> '.join(cycle)}")
        state[node] = 1
        for up in linked[node].upstream:
            visit(up, [*trail, node])
        state[node] = 2
        order.append(linked[node])

    for inst in instances:
        visit(inst.id, [])
    return order


def build_plan(pipeline: Pipeline, data: str | Path, *, sources: str | Path | None = None) -> Plan:
    """Expand every stage over its axes, link the instances by their paths, check that source inputs exist."""
    data = Path(data).absolute()
    sequences, skipped = find_sources(pipeline, data, Path(sources) if sources is not None else None)
    instances: list[StageInstance] = []
    for stage in pipeline.stages:
        instances.extend(_expand_stage(pipeline, stage, sequences, data))
    ids = [i.id for i in instances]
    if len(set(ids)) != len(ids):
        raise PipelineError(f"{pipeline.path}: two stage instances share a name")
    ordered = _link(instances, pipeline)
    index = _PathIndex()
    for inst in ordered:
        for out in inst.outputs:
            index.add(out, inst.id)
    for inst in ordered:
        for path in inst.inputs:
            if not index.related(path) and not abs_path(data, path).exists():
                raise PipelineError(
                    f"{pipeline.path}: stage {inst.stage!r}: input {path} of {inst.id} does not exist "
                    f"(relative to {data}) and no stage writes it"
                )
    return Plan(
        pipeline=pipeline,
        data=data,
        sequences=tuple(sequences),
        instances=tuple(ordered),
        skipped_sources=tuple(skipped),
        by_id={i.id: i for i in ordered},
    )
