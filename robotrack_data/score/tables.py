"""Dataset-level tables in the style of the paper's Tables 1 and 2, from per-sequence scores.

For each method (a run name ``RUN``) the forward run is ``sequences/<seq>/scores/RUN`` and the reverse run,
when present, ``sequences/<seq>/scores/RUN-rev`` (its track must have ``"reverse": true``). ``combined``
pools the frames (dynamic) or the final frames (static) of both directions.

* dynamic (Table 2): per axis x, y, z and 3D: mean μ (mean absolute error per axis, mean 3D error), σ, max,
  % < 1 cm, % > 5 cm; signed bias and bias ratio per axis — over all frames of all sequences, per direction;
* static (Table 1): the static endpoint errors (translation cm, rotation deg): mean, std, min, max over the
  sequences' runs, per direction;
* per sequence: the 3D error statistics of the combined direction, methods side by side.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from robotrack_data.score.exceptions import ScoreError
from robotrack_data.score.summary import AXES, direction_stats, static_stats
from robotrack_data.sequence import dataset_sequence_dirs
from robotrack_data.sidecars import read_sidecar, write_sidecar
from robotrack_data.tables import column_vectors, read_table

DIRECTIONS = ("forward", "reverse", "combined")
REVERSE_SUFFIX = "-rev"


@dataclass
class RunScore:
    sequence: str
    run: str
    reverse: bool
    err: np.ndarray  # (n_valid, 3) m
    static: dict[str, Any] | None
    init_kind: str | None = None  # where the track's start came from: truth, calibration, file (meta.json init)


@dataclass
class DatasetTables:
    methods: list[str]
    sequences: list[str]
    dynamic: dict[str, dict[str, Any]]  # method -> direction -> position_stats
    static: dict[str, dict[str, Any]]  # method -> direction -> static_stats
    per_sequence: dict[str, dict[str, Any]]  # method -> sequence -> position_stats (combined)
    missing: list[str] = field(default_factory=list)
    err_3d_cm: dict[str, np.ndarray] = field(default_factory=dict)  # method -> 3D errors, both directions pooled
    # "<sequence>\n<method>" -> 3D errors of that sequence, both directions pooled (the per-sequence violins)
    err_3d_by_sequence_cm: dict[str, np.ndarray] = field(default_factory=dict)
    # method -> where its runs started (truth, calibration, file) and what their static endpoints were scored against
    provenance: dict[str, dict[str, Any]] = field(default_factory=dict)


def read_run_score(score_dir: Path) -> RunScore:
    """The valid-frame errors and the static endpoint error of one ``scores/<run>/`` folder."""
    if not (score_dir / "summary.json").is_file():
        raise ScoreError(f"{score_dir}: no readable summary.json (no such file)")
    summary = read_sidecar(score_dir / "summary.json", "score_summary", error=ScoreError)
    table = read_table(score_dir / "errors.parquet", "errors")
    valid = np.asarray(table.column("valid").to_pylist(), dtype=bool)
    return RunScore(
        sequence=str(summary.get("sequence", score_dir.parent.parent.name)),
        run=score_dir.name,
        reverse=bool(summary.get("reverse", False)),
        err=column_vectors(table, "err")[valid],
        static=summary.get("static"),
        init_kind=_init_kind(summary.get("track_meta") or {}),
    )


def _init_kind(meta: dict[str, Any]) -> str | None:
    """A track's start: ``meta.json``'s ``init.kind``; a fused track's from its two sources."""
    init = meta.get("init")
    if isinstance(init, dict) and isinstance(init.get("kind"), str):
        return init["kind"]
    kinds = {_init_kind(m) for m in (meta.get("sources") or {}).values() if isinstance(m, dict)}
    kinds.discard(None)
    return ",".join(sorted(kinds)) if kinds else None  # type: ignore[arg-type]


def dataset_sequences(dataset: Path) -> list[Path]:
    dirs = dataset_sequence_dirs(dataset)
    if dirs is None:
        raise ScoreError(f"{dataset}: not a dataset (no sequences/ folder)")
    return dirs


def dataset_tables(dataset: str | Path, methods: list[str]) -> DatasetTables:
    """Collect the per-sequence scores of ``methods`` and compute the tables."""
    if not methods:
        raise ScoreError("name at least one track")
    seqs = dataset_sequences(Path(dataset))
    per_sequence: dict[str, dict[str, Any]]
    dynamic, static, per_sequence, missing, err_3d, by_sequence = {}, {}, {}, [], {}, {}
    provenance: dict[str, dict[str, Any]] = {}
    for method in methods:
        runs: dict[str, list[RunScore]] = {"forward": [], "reverse": []}
        per_sequence[method] = {}
        for seq in seqs:
            found = []
            for direction, run in (("forward", method), ("reverse", method + REVERSE_SUFFIX)):
                score_dir = seq / "scores" / run
                if not (score_dir / "errors.parquet").is_file():
                    if direction == "forward":
                        missing.append(f"{seq.name}/scores/{run}")
                    continue
                rs = read_run_score(score_dir)
                if rs.reverse != (direction == "reverse"):
                    raise ScoreError(
                        f"{score_dir}: the track's reverse flag is {rs.reverse}, but the name says {direction}"
                    )
                runs[direction].append(rs)
                found.append(rs)
            if found:
                per_sequence[method][seq.name] = direction_stats([r.err for r in found], [])["forward"]
                errs = np.concatenate([r.err for r in found])
                by_sequence[f"{seq.name}\n{method}"] = 100 * np.linalg.norm(errs, axis=1)
        if not runs["forward"] and not runs["reverse"]:
            raise ScoreError(f"no sequence of {dataset} has scores of track {method!r}: run `rtd score` first")
        dynamic[method] = direction_stats([r.err for r in runs["forward"]], [r.err for r in runs["reverse"]])
        every = runs["forward"] + runs["reverse"]
        provenance[method] = {
            "starts": sorted({r.init_kind or "unknown" for r in every}),
            "static_against": sorted({Path(r.static["against"]).name for r in every if r.static}),
        }
        pooled = [r.err for d in ("forward", "reverse") for r in runs[d]]
        err_3d[method] = 100 * np.linalg.norm(np.concatenate(pooled), axis=1)
        ends = {d: [r.static for r in runs[d] if r.static is not None] for d in ("forward", "reverse")}
        static[method] = {
            "forward": static_stats(ends["forward"]),
            "reverse": static_stats(ends["reverse"]),
            "combined": static_stats(ends["forward"] + ends["reverse"]),
        }
    return DatasetTables(
        methods, [s.name for s in seqs], dynamic, static, per_sequence, missing, err_3d, by_sequence, provenance
    )


def _v(x: Any, fmt: str = "{:.2f}") -> str:
    return "" if x is None else fmt.format(x)


def dynamic_rows(t: DatasetTables) -> list[dict[str, Any]]:
    """Table 2 as rows: method, direction, axis (x, y, z, 3d) and the statistics (cm, %)."""
    rows = []
    for method in t.methods:
        for direction in DIRECTIONS:
            s = t.dynamic[method][direction]
            for axis in (*AXES, "3d"):
                base = {"method": method, "direction": direction, "axis": axis, "n": s["n"]}
                if s["n"] == 0:
                    rows.append(base)
                    continue
                if axis == "3d":
                    d = s["err_3d"]
                    vals = {
                        "mean_cm": d["mean_cm"],
                        "std_cm": d["std_cm"],
                        "max_cm": d["max_cm"],
                        "pct_below_1cm": d["pct_below_1cm"],
                        "pct_above_5cm": d["pct_above_5cm"],
                    }
                else:
                    a = s["axes"][axis]
                    vals = {
                        "mean_cm": a["mae_cm"],
                        "std_cm": a["abs_std_cm"],
                        "max_cm": a["max_abs_cm"],
                        "pct_below_1cm": a["pct_below_1cm"],
                        "pct_above_5cm": a["pct_above_5cm"],
                        "bias_cm": a["bias_cm"],
                        "bias_ratio": a["bias_ratio"],
                    }
                rows.append({**base, **vals})
    return rows


def static_rows(t: DatasetTables) -> list[dict[str, Any]]:
    """Table 1 as rows: method, direction, n and translation (cm) / rotation (deg) mean, std, min, max."""
    rows = []
    for method in t.methods:
        for direction in DIRECTIONS:
            s = t.static[method][direction]
            row: dict[str, Any] = {"method": method, "direction": direction, "n": s["n"]}
            for key in ("trans_cm", "rot_deg"):
                for stat in ("mean", "std", "min", "max"):
                    row[f"{key}_{stat}"] = None if s[key] is None else s[key][stat]
            rows.append(row)
    return rows


DYNAMIC_FIELDS = ["method", "direction", "axis", "n", "mean_cm", "std_cm", "max_cm", "pct_below_1cm"]
DYNAMIC_FIELDS += ["pct_above_5cm", "bias_cm", "bias_ratio"]
STATIC_FIELDS = ["method", "direction", "n"] + [
    f"{k}_{s}" for k in ("trans_cm", "rot_deg") for s in ("mean", "std", "min", "max")
]


def rows_csv(rows: list[dict[str, Any]], fields: list[str]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in fields})
    return buf.getvalue()


def tables_markdown(t: DatasetTables) -> str:
    """The three tables as markdown (cm, degrees, %)."""
    lines = ["# Dataset scores", "", f"Sequences: {len(t.sequences)}; methods: {', '.join(t.methods)}.", ""]
    if t.missing:
        lines += [f"Missing forward scores: {', '.join(t.missing)}.", ""]
    if t.provenance:
        lines += ["Errors are against the AprilTag stereo-PnP reference (rtd reference). Where the runs started:", ""]
        for method in t.methods:
            p = t.provenance.get(method) or {}
            starts = ", ".join(p.get("starts") or ["unknown"])
            truth_free = "no ground truth used" if "truth" not in (p.get("starts") or []) else "started from the truth"
            against = ", ".join(p.get("static_against") or []) or "none"
            lines.append(f"- {method}: from {starts} ({truth_free}); static endpoints against {against}")
        lines.append("")
    # a method with no reverse run at all (a fused one: each frame already the better of both directions) has
    # empty reverse rows and combined rows equal to its forward ones: the markdown shows its forward rows only
    single = {m for m in t.methods if t.dynamic[m]["reverse"]["n"] == 0 and t.static[m]["reverse"]["n"] == 0}
    if single:
        lines += [f"One run per sequence (forward rows only): {', '.join(m for m in t.methods if m in single)}.", ""]

    def shown(r: dict[str, Any]) -> bool:
        return r["method"] not in single or r["direction"] == "forward"

    lines += [
        "## Static endpoint error (final frame of each run)",
        "",
        "| method | dir | n | trans mean cm | std | min | max | rot mean ° | std | min | max |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in filter(shown, static_rows(t)):
        cells = [_v(r[f"{k}_{s}"]) for k in ("trans_cm", "rot_deg") for s in ("mean", "std", "min", "max")]
        lines.append(f"| {r['method']} | {r['direction']} | {r['n']} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Dynamic per-frame error, cm (per axis: absolute error; bias: signed mean, tracker − reference)",
        "",
        "| method | dir | axis | n | μ | σ | max | % < 1 cm | % > 5 cm | bias | bias ratio |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in filter(shown, dynamic_rows(t)):
        lines.append(
            f"| {r['method']} | {r['direction']} | {r['axis']} | {r['n']} | {_v(r.get('mean_cm'))} | "
            f"{_v(r.get('std_cm'))} | {_v(r.get('max_cm'))} | {_v(r.get('pct_below_1cm'), '{:.1f}')} | "
            f"{_v(r.get('pct_above_5cm'), '{:.1f}')} | {_v(r.get('bias_cm'), '{:+.2f}')} | "
            f"{_v(r.get('bias_ratio'), '{:.0%}')} |"
        )
    lines += ["", "## Per sequence: mean ± σ 3D error, cm (forward and reverse pooled)", ""]
    lines += ["| sequence | " + " | ".join(t.methods) + " |", "|---|" + "---|" * len(t.methods)]
    for seq in t.sequences:
        cells = []
        for method in t.methods:
            s = t.per_sequence[method].get(seq)
            d = None if s is None else s["err_3d"]
            cells.append("–" if d is None else f"{d['mean_cm']:.2f} ± {d['std_cm']:.2f}")
        lines.append(f"| {seq} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def tables_json(t: DatasetTables) -> dict[str, Any]:
    return {
        "methods": t.methods,
        "sequences": t.sequences,
        "missing": t.missing,
        "dynamic": t.dynamic,
        "provenance": t.provenance,
        "static": t.static,
        "per_sequence": t.per_sequence,
    }


def per_sequence_rows(t: DatasetTables) -> list[dict[str, Any]]:
    """Per sequence and method: 3D error statistics (cm, %), forward and reverse pooled."""
    rows = []
    for seq in t.sequences:
        for method in t.methods:
            s = t.per_sequence[method].get(seq)
            if s is None or s["err_3d"] is None:
                continue
            d = s["err_3d"]
            rows.append({"sequence": seq, "method": method, "n": s["n"], **{k: d[k] for k in PER_SEQUENCE_FIELDS[3:]}})
    return rows


PER_SEQUENCE_FIELDS = ["sequence", "method", "n", "mean_cm", "std_cm", "median_cm", "max_cm"]
PER_SEQUENCE_FIELDS += ["pct_below_1cm", "pct_above_5cm"]


def write_dataset_tables(
    dataset: str | Path, t: DatasetTables, *, out: str | Path | None = None, force: bool = False, plots: bool = False
) -> Path:
    """``out`` (default ``DATASET/scores/``): tables.md, static.csv, dynamic.csv, per_sequence.csv, tables.json
    (atomically).

    With ``plots``: also ``violin.png`` (3D error per method, clipped at 15 cm) and ``cdf.png``.
    """
    from robotrack_data.atomic import atomic_dir

    out = Path(out) if out is not None else Path(dataset) / "scores"
    with atomic_dir(out, force=force) as tmp:
        (tmp / "tables.md").write_text(tables_markdown(t))
        (tmp / "static.csv").write_text(rows_csv(static_rows(t), STATIC_FIELDS))
        (tmp / "dynamic.csv").write_text(rows_csv(dynamic_rows(t), DYNAMIC_FIELDS))
        (tmp / "per_sequence.csv").write_text(rows_csv(per_sequence_rows(t), PER_SEQUENCE_FIELDS))
        write_sidecar(tmp / "tables.json", tables_json(t), "score_tables")
        if plots:
            from robotrack_data.score.plots import plot_cdf, plot_violin

            plot_violin(t.err_3d_by_sequence_cm, tmp / "violin.png")
            plot_cdf(t.err_3d_cm, tmp / "cdf.png")
    return out
