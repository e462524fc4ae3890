"""``rtd report``: the static HTML report, checked as files and as a person sees it in headless Chromium.

The Chromium tests need Debian's ``chromium`` and ``chromium-driver`` (``.ci/run`` installs them) and the
``selenium`` package (the ``test`` extra); they skip, saying which is missing, otherwise. Selenium is pointed
at ``/usr/bin/chromedriver`` explicitly, so it never tries to download a driver or a browser. The front page's
screenshot is saved to ``test-artifacts/report_front.png`` (and a sequence page's next to it); the test prints
the paths.
"""

from __future__ import annotations

import base64
import html
import json
import shutil
import tempfile
import time
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

import cv2
import numpy as np
import pyarrow as pa
import pytest
from click.testing import CliRunner

from robotrack_data.cli.main import cli
from tests.test_overlay import DATASET_NAME, TRACKER_RUN, ReportDataset, build_report_dataset

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
ARTIFACTS = Path(__file__).resolve().parents[1] / "test-artifacts"
METHODS = (TRACKER_RUN, "truth")
RUNS = (TRACKER_RUN, TRACKER_RUN + "-rev", "truth")
# the H.264 the report embeds: libx264 High profile, yuv420p
H264_TYPE = 'video/mp4; codecs="avc1.64001E"'


@pytest.fixture(scope="session")
def report(tmp_path_factory: pytest.TempPathFactory) -> tuple[ReportDataset, Path, dict[str, bool]]:
    """The report of the shared dataset, and which runs had an overlay before (tests/test_overlay.py makes one)."""
    ds = build_report_dataset(tmp_path_factory)
    out = ds.root / "report"
    had_overlay = {run: (ds.seq / "tracks" / run / "overlay_left.mp4").is_file() for run in RUNS}
    t0 = time.perf_counter()
    res = CliRunner().invoke(cli, ["report", str(ds.dataset), "--tracks", ",".join(METHODS), "--out", str(out)])
    seconds = time.perf_counter() - t0
    assert res.exit_code == 0, res.output
    made = sum(not v for v in had_overlay.values())
    print(f"\nrtd report of the test dataset ({len(RUNS)} runs, {made} overlays made): {seconds:.1f} s")
    return ds, out, had_overlay


class _Links(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.refs: list[tuple[str, str]] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        for name, value in attrs:
            if name in ("src", "href") and value is not None:
                self.refs.append((tag, value))


def _summary(ds: ReportDataset, run: str) -> dict:
    return json.loads((ds.seq / "scores" / run / "summary.json").read_text())


def test_regime_spans_cover_contiguous_frames():
    from robotrack_data.score.plots import _regime_spans

    spans = _regime_spans(np.arange(5), ["stable", "stable", "rotation", None, "rotation"])
    assert spans == [(-0.5, 1.5, "stable"), (1.5, 2.5, "rotation"), (3.5, 4.5, "rotation")]


@pytest.mark.slow
def test_report_files_and_links(report):
    ds, out, had_overlay = report
    manifest = json.loads((out / "report.json").read_text())
    assert manifest["methods"] == list(METHODS) and manifest["sequences"] == ["seq"]
    assert sorted(r["run"] for r in manifest["runs"]) == sorted(RUNS)
    for r in manifest["runs"]:
        assert r["overlay"] == ("copied" if had_overlay[r["run"]] else "generated"), "missing overlays are made"
        assert sorted(r["videos"]) == ["left", "right"]
    assert not all(had_overlay.values()), "the report made at least one overlay itself"
    for run in RUNS:
        assert (ds.seq / "tracks" / run / "overlay_left.mp4").is_file(), "made as rtd overlay makes them"
    pages = sorted(out.rglob("*.html"))
    assert [p.relative_to(out).as_posix() for p in pages] == ["index.html", "sequences/seq/index.html"]
    n_refs = 0
    for page in pages:
        parser = _Links()
        parser.feed(page.read_text(encoding="utf-8"))
        for tag, ref in parser.refs:
            parts = urlsplit(ref)
            assert not parts.scheme and not parts.netloc and not ref.startswith("/"), f"{page}: {ref} is not relative"
            if not parts.path:
                continue  # an in-page #anchor
            target = (page.parent / unquote(parts.path)).resolve()
            assert target.is_file(), f"{page}: <{tag}> {ref} is missing"
            assert target.is_relative_to(out.resolve()), f"{page}: {ref} points outside the report"
            n_refs += 1
    assert n_refs >= 3 + 3 * (2 + 2 + 1) + 2, "plots, overlay videos, contact sheets, style sheet, page links"
    index = (out / "index.html").read_text(encoding="utf-8")
    assert "data &amp; &lt;i&gt;" in index and "<i>" not in index, "the dataset name is escaped"
    assert "<script" not in index

    res = CliRunner().invoke(cli, ["report", str(ds.dataset), "--tracks", TRACKER_RUN, "--out", str(out)])
    assert res.exit_code == 1 and "--force" in res.output
    res = CliRunner().invoke(cli, ["report", str(ds.dataset), "--tracks", "nope", "--out", str(ds.root / "r2")])
    assert res.exit_code == 1 and "nope" in res.output and not (ds.root / "r2").exists()


@pytest.mark.slow
def test_report_without_overlays_says_so(report, tmp_path):
    ds, _, _ = report
    data = tmp_path / "data"
    shutil.copytree(ds.dataset, data)
    for f in (data / "sequences" / "seq" / "tracks" / "truth").glob("overlay*"):
        f.unlink()
    out = tmp_path / "report"
    res = CliRunner().invoke(cli, ["report", str(data), "--tracks", "truth", "--out", str(out), "--no-overlay"])
    assert res.exit_code == 0, res.output
    page = (out / "sequences" / "seq" / "index.html").read_text(encoding="utf-8")
    assert "No overlay video for truth" in page and "<video" not in page


@pytest.mark.slow
def test_a_stale_overlay_is_made_anew_or_left_out(report, tmp_path):
    from robotrack_data.report.overlay import overlay_is_current
    from robotrack_data.score.poses import read_track
    from robotrack_data.tables import write_table

    ds, _, _ = report
    data = tmp_path / "data"
    shutil.copytree(ds.dataset, data)
    track_dir = data / "sequences" / "seq" / "tracks" / "truth"
    assert overlay_is_current(track_dir)
    table = read_track(track_dir).table
    T = np.asarray(table.column("T_cam_base").to_pylist())
    T[:, 3] += 0.05  # the run's poses change under its overlay (row-major 4x4: x translation)
    column = pa.array([list(t) for t in T], type=table.schema.field("T_cam_base").type)
    table = table.set_column(table.schema.get_field_index("T_cam_base"), "T_cam_base", column)
    write_table(track_dir / "poses.parquet", "poses", table)
    assert not overlay_is_current(track_dir)
    out = tmp_path / "no-overlay"
    res = CliRunner().invoke(cli, ["report", str(data), "--tracks", "truth", "--out", str(out), "--no-overlay"])
    assert res.exit_code == 0, res.output
    page = (out / "sequences" / "seq" / "index.html").read_text(encoding="utf-8")
    assert "overlay video of truth is stale" in page and "<video" not in page
    out = tmp_path / "remade"
    res = CliRunner().invoke(cli, ["report", str(data), "--tracks", "truth", "--out", str(out)])
    assert res.exit_code == 0, res.output
    runs = json.loads((out / "report.json").read_text())["runs"]
    assert [r["overlay"] for r in runs] == ["generated"] and overlay_is_current(track_dir)


@pytest.mark.slow
def test_a_report_made_inside_the_dataset_names_it_by_its_folder(report, tmp_path, monkeypatch):
    """``rtd report .`` as a pipeline stage runs it (in the dataset folder): the title names the folder."""
    ds, _, _ = report
    monkeypatch.chdir(ds.dataset)
    out = tmp_path / "report"
    res = CliRunner().invoke(cli, ["report", ".", "--tracks", "truth", "--out", str(out), "--no-overlay"])
    assert res.exit_code == 0, res.output
    name = html.escape(DATASET_NAME)  # "data &amp; &lt;i&gt;"
    index = (out / "index.html").read_text(encoding="utf-8")
    assert f"<title>rtd report: {name}</title>" in index and f"<h1>rtd report: {name}</h1>" in index
    assert f"Dataset {name}: 1 sequences" in index and "Dataset ." not in index
    page = (out / "sequences" / "seq" / "index.html").read_text(encoding="utf-8")
    assert f"Dataset {name};" in page and "Dataset ." not in page
    assert json.loads((out / "report.json").read_text())["dataset_name"] == DATASET_NAME


# ----------------------------------------------------------------------------------------------------------
# in Chromium


@pytest.fixture(scope="module")
def browser():
    missing = [str(p) for p in (CHROMIUM, CHROMEDRIVER) if not p.is_file()]
    if missing:
        pytest.skip(f"headless Chromium test needs Debian chromium + chromium-driver; missing {', '.join(missing)}")
    webdriver = pytest.importorskip("selenium.webdriver", reason="the Chromium test needs selenium (test extra)")
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    profile = tempfile.mkdtemp(prefix="rtd-chromium-")
    for flag in (
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-dev-shm-usage",
        "--window-size=1280,900",
        f"--user-data-dir={profile}",
    ):
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
    driver.set_page_load_timeout(30)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def _open(driver, page: Path) -> None:
    driver.get(page.resolve().as_uri())
    _wait(driver, "return document.readyState === 'complete'", "the page to load")


def _wait(driver, script: str, what: str, timeout_s: float = 15.0):
    deadline = time.monotonic() + timeout_s
    while True:
        value = driver.execute_script(script)
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.1)


def _images(driver) -> list[dict]:
    _wait(driver, "return Array.from(document.images).every(i => i.complete)", "the images to finish loading")
    return driver.execute_script(
        "return Array.from(document.images).map(i => ({src: i.getAttribute('src'), w: i.naturalWidth, "
        "h: i.naturalHeight, shown: i.getBoundingClientRect().width}))"
    )


def _cells(driver) -> list[dict]:
    """Every table cell with a data-key: its visible text and its row's data attributes."""
    return driver.execute_script(
        "return Array.from(document.querySelectorAll('td[data-key]')).map(td => ({"
        "key: td.dataset.key, text: td.innerText.trim(), table: td.closest('table').id, "
        "row: {...td.parentElement.dataset}}))"
    )


def _screenshot(driver, name: str) -> Path:
    """A full-page PNG screenshot (Chrome DevTools Protocol, beyond the viewport) under test-artifacts/."""
    shot = driver.execute_cdp_cmd("Page.captureScreenshot", {"format": "png", "captureBeyondViewport": True})
    ARTIFACTS.mkdir(exist_ok=True)
    path = ARTIFACTS / name
    path.write_bytes(base64.b64decode(shot["data"]))
    return path


def _cell(cells: list[dict], table: str, key: str, **row: str) -> str:
    found = [c["text"] for c in cells if c["table"] == table and c["key"] == key and row.items() <= c["row"].items()]
    assert len(found) == 1, (table, key, row, found)
    return found[0]


@pytest.mark.slow
def test_front_page_in_chromium(report, browser):
    ds, out, _ = report
    _open(browser, out / "index.html")
    assert browser.title == f"rtd report: {DATASET_NAME}", "the escaped name reads as text"
    assert browser.execute_script("return document.querySelectorAll('h1 i').length") == 0
    images = _images(browser)
    assert len(images) == 3
    for img in images:
        assert img["w"] > 0 and img["h"] > 0 and img["shown"] > 0, f"image not loaded or not shown: {img}"

    cells = _cells(browser)
    checked = 0
    for method in METHODS:
        for direction, run in (("forward", method), ("reverse", method + "-rev")):
            if run not in RUNS:
                assert _cell(cells, "dynamic", "n", method=method, direction=direction, axis="3d") == "0"
                continue
            s = _summary(ds, run)
            d = s["dynamic"]
            assert _cell(cells, "dynamic", "n", method=method, direction=direction, axis="3d") == str(d["n"])
            for key in ("mean_cm", "std_cm", "max_cm"):
                want = f"{d['err_3d'][key]:.2f}"
                assert _cell(cells, "dynamic", key, method=method, direction=direction, axis="3d") == want
                checked += 1
            for key in ("pct_below_1cm", "pct_above_5cm"):
                want = f"{d['err_3d'][key]:.1f}"
                assert _cell(cells, "dynamic", key, method=method, direction=direction, axis="3d") == want
            for axis in ("x", "y", "z"):
                a = d["axes"][axis]
                row = {"method": method, "direction": direction, "axis": axis}
                assert _cell(cells, "dynamic", "mean_cm", **row) == f"{a['mae_cm']:.2f}"
                assert _cell(cells, "dynamic", "bias_cm", **row) == f"{a['bias_cm']:+.2f}"
                assert _cell(cells, "dynamic", "bias_ratio", **row) == f"{a['bias_ratio']:.0%}"
                checked += 3
            st = s["static"]
            assert (
                _cell(cells, "static", "trans_cm_mean", method=method, direction=direction) == f"{st['trans_cm']:.2f}"
            )
            assert _cell(cells, "static", "rot_deg_mean", method=method, direction=direction) == f"{st['rot_deg']:.2f}"
            checked += 2
    # the one sequence's per-sequence row of "truth" (forward only) is that run's summary
    truth = _summary(ds, "truth")["dynamic"]["err_3d"]
    for key in ("mean_cm", "median_cm", "max_cm"):
        assert _cell(cells, "per-sequence", key, sequence="seq", method="truth") == f"{truth[key]:.2f}"
    assert checked == 14 * len(RUNS), "3D, per-axis and static numbers of every run"
    path = _screenshot(browser, "report_front.png")
    shot = cv2.imread(str(path))
    assert shot is not None and shot.shape[1] >= 1000 and shot.shape[0] > 900 and float(shot.std()) > 10
    print(f"\nscreenshot of the report's front page: {path}")


@pytest.mark.slow
def test_sequence_page_in_chromium(report, browser):
    ds, out, _ = report
    _open(browser, out / "index.html")
    browser.find_element("link text", "seq").click()
    _wait(
        browser,
        "return document.readyState === 'complete' && location.href.endsWith('sequences/seq/index.html')",
        "the sequence page",
    )
    images = _images(browser)
    assert len(images) == 1 + 3 * 3, "violin + per run: positions, error over time, contact sheet"
    for img in images:
        assert img["w"] > 0 and img["h"] > 0 and img["shown"] > 0, f"image not loaded or not shown: {img}"

    cells = _cells(browser)
    for run in RUNS:
        d = _summary(ds, run)["dynamic"]
        for key, spec in (
            ("mean_cm", "{:.2f}"),
            ("std_cm", "{:.2f}"),
            ("median_cm", "{:.2f}"),
            ("rmse_cm", "{:.2f}"),
            ("max_cm", "{:.2f}"),
            ("pct_below_1cm", "{:.1f}"),
            ("pct_above_5cm", "{:.1f}"),
        ):
            assert _cell(cells, f"run-{run}-3d", key, run=run) == spec.format(d["err_3d"][key])
        assert _cell(cells, f"run-{run}-3d", "recall_auc", run=run) == f"{d['recall']['auc']:.3f}"
        for axis in ("x", "y", "z"):
            a = d["axes"][axis]
            assert _cell(cells, f"run-{run}-axes", "mae_cm", run=run, axis=axis) == f"{a['mae_cm']:.2f}"
            assert _cell(cells, f"run-{run}-axes", "max_abs_cm", run=run, axis=axis) == f"{a['max_abs_cm']:.2f}"

    n_videos = browser.execute_script("return document.querySelectorAll('video').length")
    assert n_videos == 2 * len(RUNS)
    if browser.execute_script(f"return document.createElement('video').canPlayType('{H264_TYPE}')") == "":
        pytest.skip(
            "this Chromium build cannot decode H.264 (canPlayType is empty): the overlay videos were not checked"
        )
    # every <video> loads: its first frame decoded (readyState >= 2, HAVE_CURRENT_DATA) at the overlay's size
    videos = _wait(
        browser,
        "const v = Array.from(document.querySelectorAll('video'));"
        "if (v.some(x => x.error)) return v.map(x => ({src: x.getAttribute('src'), error: x.error && x.error.code}));"
        "return v.every(x => x.readyState >= 2) && v.map(x => ({src: x.getAttribute('src'), w: x.videoWidth, "
        "h: x.videoHeight, d: x.duration, state: x.readyState, error: null}))",
        "the overlay videos to load",
    )
    for v in videos:
        assert v["error"] is None, f"video failed to load: {v}"
        assert (v["w"], v["h"]) == (640, 360) and v["d"] > 0, v
    # and they play to the end, as when a person presses play (muted, so headless Chromium allows it)
    browser.execute_script("document.querySelectorAll('video').forEach(v => v.play())")
    _wait(
        browser,
        "return Array.from(document.querySelectorAll('video')).every(v => v.ended && v.currentTime > 0 && !v.error)",
        "the overlay videos to play to their end",
    )
    browser.execute_script("document.querySelector('video').scrollIntoView()")
    path = ARTIFACTS / "report_sequence.png"
    assert browser.save_screenshot(str(path)), "a viewport screenshot (the full page is long and slow to capture)"
    print(f"\nscreenshot of the report's sequence page at the first overlay video: {path}")
