"""``rtd report``: a static HTML report of a dataset's scores, opened from disk (no server, no JavaScript).

Layout of the output folder (every link is relative; every asset is inside it)::

    report/
      index.html                     dataset summary: Table 1 (static), Table 2 (dynamic), per sequence, plots
      style.css
      report.json                    what went in: dataset, methods, sequences, runs, overlays, notes
      plots/violin_sequences.png     3D error per sequence and method (both directions pooled)
      plots/violin_methods.png       3D error per method; plots/cdf.png its CDF
      sequences/<seq>/index.html     per run: statistics, per-axis positions, error over time with the motion
                                     regimes, overlay videos (<video controls>) and contact sheet; a violin
      sequences/<seq>/<run>_*.png|mp4

The numbers come from ``rtd score``: ``SEQDIR/scores/<run>/summary.json`` and ``errors.parquet`` per run, and
the dataset tables of :func:`robotrack_data.score.tables.dataset_tables` (the same rows as ``tables.md``, in
the same formats: cm with 2 decimals, percentages with 1, bias ratio in whole %). Motion regimes are the
``regime`` column of the track's ``poses.parquet``. Overlay videos are copied from ``tracks/<run>/``; where a
run has none, :func:`robotrack_data.report.overlay.write_overlay` makes them (unless ``overlays=False``), and a
run whose overlay could not be made says why on its page. Every text is HTML-escaped.
"""

from __future__ import annotations

import datetime as _dt
import html
import re
import shutil
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np

from robotrack_data import __version__
from robotrack_data.atomic import atomic_dir
from robotrack_data.errors import RtdError
from robotrack_data.progress import VIEWS, ProgressFn
from robotrack_data.report.errors import ReportError
from robotrack_data.robot import RobotModel
from robotrack_data.score.errors import FrameErrors
from robotrack_data.sidecars import read_sidecar, write_sidecar

__all__ = [
    "ReportResult",
    "RunEntry",
    "build_report",
    "read_frame_errors",
    "run_regimes",
]


CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 1.5rem auto; max-width: 1200px;
       padding: 0 1rem; color: #222; line-height: 1.4; }
h1, h2, h3 { line-height: 1.2; }
h2 { border-bottom: 1px solid #ccc; padding-bottom: .2rem; margin-top: 2rem; }
table { border-collapse: collapse; margin: .6rem 0 1rem; font-size: .9rem; }
th, td { border: 1px solid #ccc; padding: .2rem .5rem; text-align: right; }
th { background: #f2f2f2; }
td.l, th.l { text-align: left; }
caption { text-align: left; font-weight: 600; padding: .2rem 0; }
img { max-width: 100%; height: auto; border: 1px solid #ddd; }
figure { margin: .8rem 0; }
figcaption { font-size: .85rem; color: #555; }
.videos, .plots { display: flex; flex-wrap: wrap; gap: .8rem; align-items: flex-start; }
.videos figure, .plots figure { flex: 1 1 45%; min-width: 300px; }
video { width: 100%; background: #000; }
.note { background: #fff6d6; border: 1px solid #e6c200; padding: .4rem .7rem; margin: .6rem 0; }
.meta { color: #555; font-size: .9rem; overflow-wrap: anywhere; }
nav a { margin-right: 1rem; }
"""


def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _fmt(x: Any, spec: str = "{:.2f}", empty: str = "–") -> str:
    return empty if x is None else spec.format(x)


def _slug(name: str, taken: set[str]) -> str:
    base = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._") or "x"
    slug, k = base, 2
    while slug in taken:
        slug, k = f"{base}-{k}", k + 1
    taken.add(slug)
    return slug


def _href(*parts: str) -> str:
    return "/".join(quote(p) for p in parts)


@dataclass
class RunEntry:
    """One scored run of one sequence, as the report shows it."""

    sequence: str
    run: str
    method: str
    direction: str  # forward | reverse
    summary: dict[str, Any]
    slug: str
    plots: dict[str, str] = field(default_factory=dict)  # name -> file (relative to the sequence page)
    videos: dict[str, str] = field(default_factory=dict)  # view -> file (relative to the sequence page)
    contact_sheet: str | None = None
    overlay: str = ""  # copied | generated | none
    notes: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class ReportResult:
    """What :func:`build_report` wrote: the folder, its front page, one page per sequence, every run."""

    out: Path
    index: Path
    pages: dict[str, Path]
    runs: list[RunEntry]
    notes: list[str]
    seconds: float


def read_frame_errors(score_dir: str | Path) -> FrameErrors:
    """``scores/<run>/errors.parquet`` as :class:`~robotrack_data.score.errors.FrameErrors`."""
    from robotrack_data.tables import column_vectors, read_table

    table = read_table(Path(score_dir) / "errors.parquet", "errors")

    def nullable(name: str) -> np.ndarray | None:
        values = table.column(name).to_pylist()
        return None if any(v is None for v in values) else np.asarray(values, dtype=np.float64)

    return FrameErrors(
        frame_index=table.column("frame_index").to_numpy(),
        stamp_ns=table.column("stamp_ns").to_numpy(),
        valid=np.asarray(table.column("valid").to_pylist(), dtype=bool),
        p_track=column_vectors(table, "p_track"),
        p_ref=column_vectors(table, "p_ref"),
        err=column_vectors(table, "err"),
        err_3d=table.column("err_3d").to_numpy(),
        trans_err_m=nullable("trans_err_m"),
        rot_err_deg=nullable("rot_err_deg"),
    )


def run_regimes(track_dir: str | Path, frame_index: np.ndarray) -> list[str | None] | None:
    """The ``regime`` of ``tracks/<run>/poses.parquet`` at each of ``frame_index``; None without a track or regimes."""
    from robotrack_data.score.poses import read_track

    track_dir = Path(track_dir)
    if not (track_dir / "poses.parquet").is_file():
        return None
    track = read_track(track_dir)
    by_frame = dict(zip(track.frame_index.tolist(), track.table.column("regime").to_pylist(), strict=True))
    regimes = [by_frame.get(int(i)) for i in frame_index]
    return regimes if any(r is not None for r in regimes) else None


# ----------------------------------------------------------------------------------------------------------
# HTML pieces


def _page(title: str, body: str, *, css: str, nav: str = "") -> str:
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f'<meta name="viewport" content="width=device-width, initial-scale=1">\n<title>{_e(title)}</title>\n'
        f'<link rel="stylesheet" href="{_e(css)}">\n</head>\n<body>\n{nav}<h1>{_e(title)}</h1>\n{body}\n'
        f'<p class="meta">Generated by rtd {_e(__version__)} on '
        f"{_e(_dt.datetime.now(_dt.UTC).strftime('%Y-%m-%d %H:%M UTC'))}.</p>\n</body>\n</html>\n"
    )


def _th(text: str, *, left: bool = False) -> str:
    return f'<th class="l">{_e(text)}</th>' if left else f"<th>{_e(text)}</th>"


def _table(
    caption: str,
    header: list[str],
    rows: Iterable[tuple[dict[str, str], list[tuple[str, str, bool]]]],
    *,
    table_id: str,
) -> str:
    """A table; each row is ``(row data-attributes, [(data-key, text, left aligned)])``; texts are escaped here."""
    out = [f'<table id="{_e(table_id)}">', f"<caption>{_e(caption)}</caption>", "<thead><tr>"]
    out += [_th(h, left=k < 2) for k, h in enumerate(header)]
    out.append("</tr></thead><tbody>")
    for attrs, cells in rows:
        a = "".join(f' data-{_e(k)}="{_e(v)}"' for k, v in attrs.items())
        out.append(f"<tr{a}>")
        for key, text, left in cells:
            cls = ' class="l"' if left else ""
            out.append(f'<td data-key="{_e(key)}"{cls}>{_e(text)}</td>')
        out.append("</tr>")
    out.append("</tbody></table>")
    return "\n".join(out)


def _figure(src: str, caption: str, alt: str) -> str:
    return (
        f'<figure><img src="{_e(src)}" alt="{_e(alt)}" loading="eager"><figcaption>{_e(caption)}</figcaption></figure>'
    )


def _note(text: str) -> str:
    return f'<p class="note">{_e(text)}</p>'


def _static_table(t: Any) -> str:
    from robotrack_data.score.tables import static_rows

    header = ["method", "direction", "n"]
    header += [f"{k} {s}" for k in ("trans cm", "rot °") for s in ("mean", "std", "min", "max")]
    rows = []
    for r in static_rows(t):
        cells = [("method", r["method"], True), ("direction", r["direction"], True), ("n", str(r["n"]), False)]
        cells += [
            (f"{k}_{s}", _fmt(r[f"{k}_{s}"]), False)
            for k in ("trans_cm", "rot_deg")
            for s in ("mean", "std", "min", "max")
        ]
        rows.append(({"method": r["method"], "direction": r["direction"]}, cells))
    return _table("Static endpoint error (final frame of each run), Table 1", header, rows, table_id="static")


def _dynamic_table(t: Any) -> str:
    from robotrack_data.score.tables import dynamic_rows

    header = ["method", "direction", "axis", "n", "μ cm", "σ cm", "max cm", "% < 1 cm", "% > 5 cm", "bias cm"]
    header.append("bias ratio")
    rows = []
    for r in dynamic_rows(t):
        cells = [
            ("method", r["method"], True),
            ("direction", r["direction"], True),
            ("axis", r["axis"], True),
            ("n", str(r["n"]), False),
            ("mean_cm", _fmt(r.get("mean_cm")), False),
            ("std_cm", _fmt(r.get("std_cm")), False),
            ("max_cm", _fmt(r.get("max_cm")), False),
            ("pct_below_1cm", _fmt(r.get("pct_below_1cm"), "{:.1f}"), False),
            ("pct_above_5cm", _fmt(r.get("pct_above_5cm"), "{:.1f}"), False),
            ("bias_cm", _fmt(r.get("bias_cm"), "{:+.2f}", ""), False),
            ("bias_ratio", _fmt(r.get("bias_ratio"), "{:.0%}", ""), False),
        ]
        rows.append(({"method": r["method"], "direction": r["direction"], "axis": r["axis"]}, cells))
    caption = (
        "Dynamic per-frame error, Table 2 (per axis: absolute error; bias: signed mean, tracker − reference; "
        "3d: Euclidean error)"
    )
    return _table(caption, header, rows, table_id="dynamic")


def _per_sequence_table(t: Any, links: Mapping[str, str]) -> str:
    header = ["sequence", "method", "n", "mean cm", "σ cm", "median cm", "max cm", "% < 1 cm", "% > 5 cm"]
    out = [
        '<table id="per-sequence">',
        "<caption>Per sequence: 3D error, forward and reverse pooled</caption>",
        "<thead><tr>" + "".join(_th(h, left=k < 2) for k, h in enumerate(header)),
        "</tr></thead><tbody>",
    ]
    for seq in t.sequences:
        for method in t.methods:
            s = t.per_sequence[method].get(seq)
            d = None if s is None else s["err_3d"]
            link = links.get(seq)
            name = f'<a href="{_e(link)}">{_e(seq)}</a>' if link else _e(seq)
            cells = [
                f'<td data-key="sequence" class="l">{name}</td>',
                f'<td data-key="method" class="l">{_e(method)}</td>',
            ]
            cells.append(f'<td data-key="n">{_e(0 if s is None else s["n"])}</td>')
            for key, spec in (
                ("mean_cm", "{:.2f}"),
                ("std_cm", "{:.2f}"),
                ("median_cm", "{:.2f}"),
                ("max_cm", "{:.2f}"),
                ("pct_below_1cm", "{:.1f}"),
                ("pct_above_5cm", "{:.1f}"),
            ):
                cells.append(f'<td data-key="{key}">{_e(_fmt(None if d is None else d[key], spec))}</td>')
            out.append(f'<tr data-sequence="{_e(seq)}" data-method="{_e(method)}">' + "".join(cells) + "</tr>")
    out.append("</tbody></table>")
    return "\n".join(out)


def _run_tables(entry: RunEntry) -> str:
    s = entry.summary
    d = s["dynamic"]
    e3 = d.get("err_3d")
    rid = f"run-{entry.slug}"
    head = (
        f'<p class="meta">{_e(s["n_valid"])} of {_e(s["n_frames"])} frames with a valid reference tag pose; '
        f"robot {_e(s.get('robot', '?'))}; reverse run: {'yes' if s.get('reverse') else 'no'}.</p>"
    )
    keys = [
        ("mean_cm", "mean", "{:.2f}"),
        ("std_cm", "σ", "{:.2f}"),
        ("median_cm", "median", "{:.2f}"),
        ("rmse_cm", "RMSE", "{:.2f}"),
        ("min_cm", "min", "{:.2f}"),
        ("max_cm", "max", "{:.2f}"),
        ("pct_below_1cm", "% < 1 cm", "{:.1f}"),
        ("pct_above_5cm", "% > 5 cm", "{:.1f}"),
    ]
    cells = [("n", str(d["n"]), False)] + [(k, _fmt(None if e3 is None else e3[k], spec), False) for k, _, spec in keys]
    cells.append(("recall_auc", _fmt((d.get("recall") or {}).get("auc"), "{:.3f}"), False))
    t3 = _table(
        f"{entry.run}: 3D error, cm (tracker-implied tag position − reference)",
        ["n", *[label + (" cm" if k.endswith("_cm") else "") for k, label, _ in keys], "recall area 0–5 cm"],
        [({"run": entry.run}, cells)],
        table_id=f"{rid}-3d",
    )
    axis_rows = []
    for axis in ("x", "y", "z"):
        a = (d.get("axes") or {}).get(axis)
        g = lambda k, a=a: None if a is None else a[k]  # noqa: E731
        axis_rows.append(
            (
                {"run": entry.run, "axis": axis},
                [
                    ("axis", axis, True),
                    ("mae_cm", _fmt(g("mae_cm")), False),
                    ("abs_std_cm", _fmt(g("abs_std_cm")), False),
                    ("max_abs_cm", _fmt(g("max_abs_cm")), False),
                    ("pct_below_1cm", _fmt(g("pct_below_1cm"), "{:.1f}"), False),
                    ("pct_above_5cm", _fmt(g("pct_above_5cm"), "{:.1f}"), False),
                    ("bias_cm", _fmt(g("bias_cm"), "{:+.2f}"), False),
                    ("bias_ratio", _fmt(g("bias_ratio"), "{:.0%}"), False),
                ],
            )
        )
    tax = _table(
        f"{entry.run}: per axis (x horizontal, y vertical, z depth), cm",
        ["axis", "MAE", "σ", "max", "% < 1 cm", "% > 5 cm", "bias (signed mean)", "bias ratio"],
        axis_rows,
        table_id=f"{rid}-axes",
    )
    extra = []
    st = s.get("static")
    if st is not None:
        extra.append(
            f'<p data-run="{_e(entry.run)}" data-key="static">Static endpoint error '
            f"(frame {_e(st.get('frame_index'))}): "
            f"translation {_e(_fmt(st.get('trans_cm')))} cm, rotation {_e(_fmt(st.get('rot_deg')))}°.</p>"
        )
    pe = s.get("pose_vs_truth")
    if pe is not None:
        extra.append(
            f"<p>T_cam_base against the ground truth: translation mean {_e(_fmt(pe['trans_mean_cm']))} cm "
            f"(max {_e(_fmt(pe['trans_max_cm']))} cm), rotation mean {_e(_fmt(pe['rot_mean_deg']))}° "
            f"(max {_e(_fmt(pe['rot_max_deg']))}°) over {_e(pe['n'])} frames.</p>"
        )
    return "\n".join([head, t3, tax, *extra])


def _run_section(entry: RunEntry) -> str:
    parts = [
        f'<h2 id="{_e(entry.slug)}">{_e(entry.run)} <small>({_e(entry.method)}, {_e(entry.direction)})</small></h2>'
    ]
    parts.append(_run_tables(entry))
    captions = {
        "positions": "Tag position per axis: track (line) and reference (dots), cm",
        "error": "Error over time (3D and signed per axis, cm); background: motion regime of the tracker",
    }
    parts.append('<div class="plots">')
    for name, src in entry.plots.items():
        parts.append(_figure(src, captions.get(name, name), f"{entry.run} {name}"))
    parts.append("</div>")
    if entry.videos:
        parts.append('<div class="videos">')
        for view, src in entry.videos.items():
            parts.append(
                f'<figure><video controls muted preload="auto" src="{_e(src)}" data-run="{_e(entry.run)}" '
                f'data-view="{_e(view)}"></video><figcaption>{_e(entry.run)} overlay, {_e(view)} view: tracked '
                "silhouette outline (magenta), reference tag axes where valid (H.264)</figcaption></figure>"
            )
        parts.append("</div>")
    if entry.contact_sheet:
        parts.append(
            _figure(entry.contact_sheet, f"{entry.run}: contact sheet of sampled overlay frames", "contact sheet")
        )
    parts += [_note(n) for n in entry.notes]
    return "\n".join(parts)


# ----------------------------------------------------------------------------------------------------------
# building


def _overlay_for(
    seq_dir: Path,
    entry: RunEntry,
    page_dir: Path,
    *,
    make: bool,
    robot: RobotModel | None,
    robots: dict[tuple[str, str | None], RobotModel],
    views: tuple[str, ...],
) -> None:
    """Copy (or make, then copy) the run's overlay videos and contact sheet next to its page."""
    from robotrack_data.report.overlay import overlay_is_current

    track_dir = seq_dir / "tracks" / entry.run
    have = [v for v in views if (track_dir / f"overlay_{v}.mp4").is_file()]
    if have and not overlay_is_current(track_dir):
        have = []  # drawn from other poses (the run was replaced), or by an rtd that did not record them
        if not make:
            entry.overlay = "none"
            entry.notes.append(
                f"The overlay video of {entry.run} is stale (drawn from other poses than its poses.parquet) and is "
                f"not shown; remake it with `rtd overlay {seq_dir} --track {entry.run} --force`."
            )
            return
        entry.notes.append(f"The overlay video of {entry.run} was stale (drawn from other poses) and was made anew.")
    if not have and make:
        from robotrack_data.report.overlay import robot_spec_from_track, write_overlay
        from robotrack_data.robot import load_robot
        from robotrack_data.score.poses import read_track
        from robotrack_data.sequence import Sequence

        try:
            model = robot
            if model is None:
                spec = robot_spec_from_track(read_track(track_dir).meta)
                if spec not in robots:
                    robots[spec] = load_robot(spec[0], ee_link=spec[1])
                model = robots[spec]
            write_overlay(Sequence.open(seq_dir), entry.run, model, views=views, force=True)
            entry.overlay = "generated"
            have = list(views)
        except RtdError as err:
            entry.overlay = "none"
            entry.notes.append(f"The overlay video of {entry.run} could not be generated: {err}")
            return
    elif not have:
        entry.overlay = "none"
        entry.notes.append(
            f"No overlay video for {entry.run} (not generated on request); make one with "
            f"`rtd overlay {seq_dir} --track {entry.run}`."
        )
        return
    else:
        entry.overlay = "copied"
    for v in views:
        if v not in have:
            entry.notes.append(f"No {v} overlay video in {track_dir}.")
            continue
        name = f"{entry.slug}_overlay_{v}.mp4"
        shutil.copyfile(track_dir / f"overlay_{v}.mp4", page_dir / name)
        entry.videos[v] = name
    if (track_dir / "contact_sheet.png").is_file():
        name = f"{entry.slug}_contact_sheet.png"
        shutil.copyfile(track_dir / "contact_sheet.png", page_dir / name)
        entry.contact_sheet = name


def dataset_name(dataset: str | Path) -> str:
    """What the report calls ``dataset``: its folder's name, also for ``.`` or ``..`` (the resolved path's name)."""
    resolved = Path(dataset).resolve()
    return resolved.name or str(resolved)  # the file system root has no name


def build_report(
    dataset: str | Path,
    methods: list[str],
    out: str | Path,
    *,
    force: bool = False,
    overlays: bool = True,
    robot: RobotModel | None = None,
    views: Iterable[str] = VIEWS,
    progress: ProgressFn | None = None,
) -> ReportResult:
    """Write the HTML report of ``methods`` (run names; reverse runs ``RUN-rev`` are found) on ``dataset`` into ``out``.

    ``overlays``: make the overlay videos of runs that have none (``robot``: the model to render; None: each
    track's own robot from its meta.json, else the built-in med7); ``views``: which views' overlays to show.
    ``progress(done, total)`` counts the runs. ``out`` is written atomically as a whole and replaced only
    with ``force``.
    """
    from robotrack_data.score.plots import plot_cdf, plot_error_over_time, plot_positions, plot_violin
    from robotrack_data.score.tables import REVERSE_SUFFIX, dataset_sequences, dataset_tables

    t0 = time.perf_counter()
    dataset, out = Path(dataset), Path(out)
    name = dataset_name(dataset)
    views = tuple(dict.fromkeys(views))
    if not views or any(v not in VIEWS for v in views):
        raise ReportError(f"views must be some of {', '.join(VIEWS)}, got {', '.join(views) or 'none'}")
    methods = [m for m in dict.fromkeys(methods) if m]
    if not methods:
        raise ReportError("name at least one track in `methods`", param="methods")
    from robotrack_data.atomic import check_output

    check_output(out, force=force)  # before the overlays are drawn
    try:
        if out.resolve().is_relative_to(dataset.resolve() / "sequences"):
            raise ReportError(f"{out}: the report cannot be written inside the dataset's sequences/ folder")
    except OSError:
        pass
    tables = dataset_tables(dataset, methods)
    seq_dirs = dataset_sequences(dataset)
    plan: list[tuple[Path, str, str]] = []  # (sequence folder, method, run)
    for seq_dir in seq_dirs:
        for method in methods:
            for run in (method, method + REVERSE_SUFFIX):
                if (seq_dir / "scores" / run / "errors.parquet").is_file():
                    plan.append((seq_dir, method, run))
    total = len(plan) + 1
    notes: list[str] = []
    if tables.missing:
        notes.append(f"Missing forward scores: {', '.join(tables.missing)}.")
    runs: list[RunEntry] = []
    pages: dict[str, Path] = {}
    robots: dict[tuple[str, str | None], RobotModel] = {}
    seq_slugs: set[str] = set()
    done = 0
    with atomic_dir(out, force=force) as tmp:
        (tmp / "style.css").write_text(CSS.lstrip())
        (tmp / "plots").mkdir()
        (tmp / "sequences").mkdir()
        links: dict[str, str] = {}
        for seq_dir in seq_dirs:
            seq_runs = [(m, r) for d, m, r in plan if d == seq_dir]
            slug = _slug(seq_dir.name, seq_slugs)
            page_dir = tmp / "sequences" / slug
            page_dir.mkdir()
            links[seq_dir.name] = _href("sequences", slug, "index.html")
            run_slugs: set[str] = set()
            entries: list[RunEntry] = []
            for method, run in seq_runs:
                score_dir = seq_dir / "scores" / run
                if not (score_dir / "summary.json").is_file():
                    raise ReportError(f"{score_dir}: no readable summary.json (no such file)")
                summary = read_sidecar(score_dir / "summary.json", "score_summary", error=ReportError)
                direction = "reverse" if run.endswith(REVERSE_SUFFIX) and run != method else "forward"
                entry = RunEntry(seq_dir.name, run, method, direction, summary, _slug(run, run_slugs))
                errors = read_frame_errors(score_dir)
                title = f"{run} on {seq_dir.name}"
                plot_positions(errors, page_dir / f"{entry.slug}_positions.png", title=title)
                entry.plots["positions"] = f"{entry.slug}_positions.png"
                regimes = run_regimes(seq_dir / "tracks" / run, errors.frame_index)
                if regimes is None:
                    entry.notes.append(f"{run}: the track records no motion regimes (or its poses are missing).")
                plot_error_over_time(errors, page_dir / f"{entry.slug}_error.png", regimes=regimes, title=title)
                entry.plots["error"] = f"{entry.slug}_error.png"
                _overlay_for(seq_dir, entry, page_dir, make=overlays, robot=robot, robots=robots, views=views)
                entries.append(entry)
                runs.append(entry)
                done += 1
                if progress is not None:
                    progress(done, total)
            body = [f'<p class="meta">Dataset {_e(name)}; sequence folder {_e(seq_dir)}.</p>']
            if entries:
                violin = {e.run: 100 * read_frame_errors(seq_dir / "scores" / e.run).err_3d for e in entries}
                plot_violin({k: v[np.isfinite(v)] for k, v in violin.items()}, page_dir / "violin.png")
                body.append("<ul>" + "".join(f'<li><a href="#{_e(e.slug)}">{_e(e.run)}</a></li>' for e in entries))
                body.append("</ul>")
                body.append(_figure("violin.png", "3D error per run, cm (clipped at 15 cm)", "violin plot"))
                body += [_run_section(e) for e in entries]
            else:
                body.append(_note(f"No scores of {', '.join(methods)} for this sequence: run `rtd score` first."))
            nav = '<nav><a href="../../index.html">← dataset report</a></nav>\n'
            page = _page(f"Sequence {seq_dir.name}", "\n".join(body), css="../../style.css", nav=nav)
            (page_dir / "index.html").write_text(page, encoding="utf-8")
            pages[seq_dir.name] = out / "sequences" / slug / "index.html"

        plot_violin(tables.err_3d_by_sequence_cm, tmp / "plots" / "violin_sequences.png")
        plot_violin(tables.err_3d_cm, tmp / "plots" / "violin_methods.png")
        plot_cdf(tables.err_3d_cm, tmp / "plots" / "cdf.png")
        missing_overlays = [f"{e.sequence}/{e.run}" for e in runs if e.overlay == "none"]
        if missing_overlays:
            notes.append(f"Runs without an overlay video: {', '.join(missing_overlays)} (see their pages).")
        body = [
            f'<p class="meta">Dataset {_e(name)}: {len(tables.sequences)} sequences; methods '
            f"{_e(', '.join(methods))} (reverse runs: RUN{_e(REVERSE_SUFFIX)}). Errors are the tracker-implied tag "
            "position minus the AprilTag stereo-PnP reference, in the left camera frame (x horizontal, y vertical, "
            "z depth), in cm.</p>",
            *[_note(n) for n in notes],
            "<h2>Tables</h2>",
            _static_table(tables),
            _dynamic_table(tables),
            _per_sequence_table(tables, links),
            "<h2>Plots</h2>",
            '<div class="plots">',
            _figure("plots/violin_sequences.png", "3D error per sequence and method, cm (clipped at 15 cm)", "violin"),
            _figure("plots/violin_methods.png", "3D error per method, cm, all sequences (clipped at 15 cm)", "violin"),
            _figure("plots/cdf.png", "CDF of the 3D error per method", "cdf"),
            "</div>",
            "<h2>Sequences</h2>",
            "<ul>"
            + "".join(
                f'<li><a href="{_e(links[s.name])}">{_e(s.name)}</a> — '
                f"{_e(', '.join(e.run for e in runs if e.sequence == s.name) or 'no scores')}</li>"
                for s in seq_dirs
            )
            + "</ul>",
        ]
        (tmp / "index.html").write_text(_page(f"rtd report: {name}", "\n".join(body), css="style.css"), "utf-8")
        manifest = {
            "format": "rtd-report",
            "rtd_version": __version__,
            "dataset": str(dataset),
            "dataset_name": name,
            "methods": methods,
            "sequences": tables.sequences,
            "missing": tables.missing,
            "runs": [
                {
                    "sequence": e.sequence,
                    "run": e.run,
                    "method": e.method,
                    "direction": e.direction,
                    "page": f"{links[e.sequence]}#{e.slug}",
                    "overlay": e.overlay,
                    "videos": e.videos,
                    "notes": e.notes,
                }
                for e in runs
            ],
            "notes": notes,
        }
        write_sidecar(tmp / "report.json", manifest, "report", allow_nan=True)
        done += 1
        if progress is not None:
            progress(done, total)
    return ReportResult(out, out / "index.html", pages, runs, notes, time.perf_counter() - t0)
