"""`app.py --share`: the folder's contents and sizes, the recorded Viser scene and the .rrd read
back, and the page opened from a plain static server in headless Chromium with the app not running.
"""

import base64
import collections
import html
import re
import socket
import subprocess
import sys
import time
import urllib.request
from dataclasses import replace
from urllib.parse import urlparse

import cv2
import msgspec
import numpy as np
import pytest
import zstandard
from rerun.chunk import RrdReader

from mscv_viz.datasets import SAMPLE_ROOT, open_dataset
from mscv_viz.datasets.crop import crop_sample
from mscv_viz.errors import InputError
from mscv_viz.pipeline import Pipeline, ViewerOptions
from mscv_viz.sinks.entities import ENTITIES as E
from mscv_viz.sinks.share import ERROR_CLOUD, RRD_FILE, SCENE_FILE, ShareOptions, write_share
from mscv_viz.sinks.turntable import TurntableOptions
from tests.sinks.chromium import ARGS, CHROMIUM, needs_chromium

QUICK = ShareOptions(turntable=TurntableOptions(frames=6, width=320, gif_width=160, stills=2))


@pytest.fixture(scope="module")
def sample():
    return open_dataset("kitti2015", SAMPLE_ROOT)[0]


@pytest.fixture(scope="module")
def shared(sample, tmp_path_factory):
    frame = Pipeline(ViewerOptions(method="sgbm")).run(crop_sample(sample, 224, 720), "kitti2015")
    folder = tmp_path_factory.mktemp("share") / "pair"
    return frame, write_share(folder, frame, QUICK)


def embedded_scene(page: str) -> tuple[list[dict], list[int]]:
    """The messages of the scene Viser embedded in the page and the byte lengths of its binary
    buffers (the serialiser's format, undone: zstd over a length-prefixed msgpack header)."""
    data = base64.b64decode(re.search(r'__VISER_EMBED_DATA__="([^"]+)"', page).group(1))
    inner = zstandard.ZstdDecompressor().decompress(data[8:], max_output_size=int.from_bytes(data[:8], "little"))
    n = int.from_bytes(inner[:8], "little")
    header = msgspec.msgpack.decode(inner[8 : 8 + n])
    return [message for _, message in header["messages"]], list(header["binaryBufferLengths"])


def test_folder_contents_and_sizes(shared):
    frame, report = shared
    folder = report.folder
    assert sorted(p.name for p in folder.iterdir()) == sorted([*report.sizes, ".mscv-share"])
    assert set(report.sizes) == {
        SCENE_FILE,
        RRD_FILE,
        "turntable.gif",
        "turntable_002.jpg",
        "turntable_005.jpg",
        "README.md",
    }
    assert report.sizes == {name: (folder / name).stat().st_size for name in report.sizes}
    assert report.total_bytes < 8e6  # a 224 x 720 crop; the full KITTI pair: test_a_kitti_pair_fits_an_email
    summary = report.summary()
    assert f"{report.total_bytes / 1e6:.1f} MB" in summary and all(name in summary for name in report.sizes)
    readme = (folder / "README.md").read_text()
    assert all(name in readme for name in (SCENE_FILE, RRD_FILE, "turntable.gif", "http.server"))
    assert frame.metrics_markdown() in readme


def test_the_scene_is_the_apps_scene_recorded(shared):
    frame, report = shared
    page = (report.folder / SCENE_FILE).read_text()
    messages, buffer_bytes = embedded_scene(page)
    clouds = {m["name"]: m for m in messages if m["type"] == "PointCloudMessage"}
    assert set(clouds) == {"/" + E.cloud_prediction, ERROR_CLOUD, "/" + E.cloud_ground_truth}
    pred = clouds["/" + E.cloud_prediction]["props"]
    assert pred["precision"] == "float16" and pred["points"]["dtype"] == "<f2"
    assert report.scene_points == buffer_bytes[pred["points"]["__binary_index"]] // 6 > 1000  # 3 x 2 bytes
    error = clouds[ERROR_CLOUD]["props"]
    assert error["points"]["__binary_index"] == pred["points"]["__binary_index"]  # stored once
    assert report.scene_points < len(frame.cloud)  # voxel down-sampled
    assert any(m["type"] == "CameraFrustumMessage" and m["name"] == "/" + E.camera for m in messages)
    frustum = next(m for m in messages if m["type"] == "CameraFrustumMessage")
    assert frustum["props"]["_image_data"] is not None  # the left image inside the frustum
    assert {"SetCameraPositionMessage", "SetCameraLookAtMessage"} <= {m["type"] for m in messages}
    hidden = {m["name"] for m in messages if m["type"] == "SetSceneNodeVisibilityMessage" and not m["visible"]}
    assert {ERROR_CLOUD, "/" + E.cloud_ground_truth} <= hidden
    assert 'id="mscv-legend"' in page and "d1_all" in page  # legend and metrics overlay


def test_the_rrd_has_the_stages_and_the_blueprint_without_volumes(shared):
    _, report = shared
    reader = RrdReader(report.folder / RRD_FILE)
    paths = {str(p).strip("/") for p in reader.store().schema().entity_paths()}
    assert {E.left, E.right, E.prediction, E.cloud_prediction, E.metrics_table} <= paths
    assert not any(p.startswith("volumes/") for p in paths)
    assert len(reader.blueprints()) == 1


@pytest.mark.slow
def test_a_kitti_pair_fits_an_email(sample, tmp_path):
    """The full-resolution bundled pair (SGBM: its cloud is about as dense as MSCVNet's)."""
    frame = Pipeline(ViewerOptions(method="sgbm")).run(sample, "kitti2015")
    report = write_share(tmp_path / "kitti", frame, replace(QUICK, turntable=TurntableOptions(frames=12)))
    assert report.total_bytes < 15e6, report.summary()


# --- the page in a real browser, from a static server ------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def static_server(shared):
    """`python -m http.server` on the folder: the only server running (write_share stopped Viser's)."""
    folder = shared[1].folder
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "http.server", str(port), "--bind", "127.0.0.1"],
        cwd=folder,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 20
        while True:
            try:
                urllib.request.urlopen(url, timeout=1).close()
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        yield url, folder
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def canvas_shot(page) -> np.ndarray:
    png = page.locator("canvas").first.screenshot()
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)


def covered(shot: np.ndarray) -> float:
    """Fraction of the canvas not the background colour (its most common one)."""
    background = collections.Counter(map(tuple, shot.reshape(-1, 3))).most_common(1)[0][0]
    return float((np.abs(shot.astype(int) - background).sum(axis=2) > 30).mean())


def toggle(page, node: str, currently: str) -> None:
    """Click the eye of a scene-tree row, then close the tree and move the mouse off the canvas, so
    that the next shot is the 3D view alone."""
    tree = page.locator('button[aria-label$="scene tree"]:visible').first  # "Show ..." / "Hide ..."
    tree.click()
    for parent in ("/world", "/world/points"):
        caret = page.locator(f'[data-scene-node="{parent}"] .tabler-icon-caret-right')
        if caret.count():  # collapsed
            caret.click()
            page.wait_for_timeout(300)
    page.locator(f'[data-scene-node="{node}"] .tabler-icon-{currently}').click()
    tree.click()
    page.mouse.move(1, 1)
    page.wait_for_timeout(1500)


@pytest.mark.browser
@needs_chromium
def test_page_opens_from_a_static_server_and_renders_the_cloud(static_server, tmp_path):
    sync_api = pytest.importorskip("playwright.sync_api", reason="needs playwright (pip install playwright)")
    url, folder = static_server
    requests, outside, sockets = [], [], []

    def route(r):
        requests.append(r.request.url)
        if r.request.url.startswith(url + "/"):
            r.continue_()
        else:
            outside.append(r.request.url)
            r.abort()

    shots = {}
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.route("**/*", route)
            page.on("websocket", lambda ws: sockets.append(ws.url))
            page.goto(f"{url}/{SCENE_FILE}")
            page.wait_for_selector("canvas", timeout=30_000)
            page.wait_for_timeout(6000)  # first frame of the clouds in SwiftShader
            page.screenshot(path=str(tmp_path / "page.png"))
            assert page.locator("#mscv-legend").is_visible()
            # Only the 3D view in the shots: no legend, no "software WebGL" notice, no scene tree.
            page.add_style_tag(content="#mscv-legend, [class*=Notification] { display: none !important; }")
            page.wait_for_timeout(500)
            shots["cloud"] = canvas_shot(page)
            toggle(page, "/" + E.cloud_prediction, "eye")
            shots["no cloud"] = canvas_shot(page)
            toggle(page, ERROR_CLOUD, "eye-off")
            shots["error colours"] = canvas_shot(page)
            box = page.locator("canvas").first.bounding_box()
            x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
            page.mouse.move(x, y)
            page.mouse.down()
            page.mouse.move(x + 250, y + 60, steps=12)
            page.mouse.up()
            page.wait_for_timeout(1500)
            shots["dragged"] = canvas_shot(page)
        finally:
            browser.close()
    for name, shot in shots.items():
        cv2.imwrite(str(tmp_path / f"{name.replace(' ', '_')}.png"), shot)

    assert outside == [] and sockets == []  # nothing outside the folder, no live connection
    served = {urlparse(u).path.lstrip("/") for u in requests if not u.startswith("data:")}
    assert served <= {p.name for p in folder.iterdir()}, served
    cloud, bare = covered(shots["cloud"]), covered(shots["no cloud"])
    assert cloud > 0.02 and bare < cloud / 3, (cloud, bare)  # what covers the view is the cloud
    assert len(np.unique(shots["cloud"].reshape(-1, 3), axis=0)) > 500
    # The error-coloured cloud is drawn in the devkit palette: its blues (errors under 1/16) show.
    blue = np.abs(shots["error colours"].astype(int) - (149, 54, 49)).sum(axis=2) < 40  # BGR (49, 54, 149)
    assert blue.mean() > 0.001, blue.mean()
    changed = (np.abs(shots["dragged"].astype(int) - shots["error colours"].astype(int)).sum(axis=2) > 30).mean()
    assert changed > 0.01, changed  # the drag orbited the camera


def test_a_folder_with_someone_elses_files_is_refused_and_left_alone(tmp_path):
    from mscv_viz.sinks.share import MARKER_FILE, check_share_folder

    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "README.md").write_text("my notes")
    with pytest.raises(InputError, match=r"holds files --share did not write \(README.md\); give a new or empty"):
        check_share_folder(theirs)
    assert (theirs / "README.md").read_text() == "my notes"
    (theirs / "README.md").unlink()
    (theirs / "notes.txt").write_text("x")
    with pytest.raises(InputError, match="notes.txt"):  # any file of theirs: not a folder to write into
        check_share_folder(theirs)
    check_share_folder(tmp_path / "new")  # new and empty folders are fine
    (tmp_path / "empty").mkdir()
    check_share_folder(tmp_path / "empty")
    earlier = tmp_path / "earlier"  # an earlier share is rewritten; a file added to it is kept, unless it clashes
    earlier.mkdir()
    (earlier / MARKER_FILE).write_text("scene.html\nREADME.md\n")
    (earlier / "scene.html").write_text("old")
    (earlier / "my-slide.pdf").write_text("kept")
    check_share_folder(earlier)
    (earlier / "recording.rrd").write_text("theirs")  # not in the marker: someone else's
    with pytest.raises(InputError, match="recording.rrd"):
        check_share_folder(earlier)
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="a file of that name exists"):
        check_share_folder(tmp_path / "file")


def test_the_share_lists_what_it_wrote(shared):
    from mscv_viz.sinks.share import MARKER_FILE

    _, report = shared
    rows = [line.split() for line in (report.folder / MARKER_FILE).read_text().splitlines()]
    listed = {name for name, _ in rows}
    assert listed == set(report.sizes) and {SCENE_FILE, RRD_FILE, "README.md"} <= listed
    assert all(len(digest) == 64 for _, digest in rows)  # each file's SHA-256: an edited one is not replaced


def test_the_density_follows_the_scene_not_a_metric_constant(shared, tmp_path):
    """The same pixels ten times closer (a Middlebury-sized scene): the voxel shrinks ten times and
    the share keeps as many points; a fixed 5 cm voxel kept a few thousand of them."""
    from mscv_viz.diagnostics.pointcloud import voxel_downsample

    frame, report = shared
    near_cloud = replace(frame.cloud, xyz=frame.cloud.xyz * 0.1)
    near = replace(
        frame,
        cloud=near_cloud,
        cloud_ground_truth=replace(frame.cloud_ground_truth, xyz=frame.cloud_ground_truth.xyz * 0.1),
        max_depth_m=frame.max_depth_m * 0.1,
        voxel_m=frame.voxel_m * 0.1,
    )
    budget = replace(QUICK, scene_points=20_000, rrd_points=8_000)
    far_report = write_share(tmp_path / "far", frame, budget)
    near_report = write_share(tmp_path / "near", near, budget)
    assert far_report.scene_voxel_m == pytest.approx(10 * near_report.scene_voxel_m, rel=1e-6)
    assert near_report.scene_points == far_report.scene_points
    assert 15_000 < near_report.scene_points <= 20_000  # the budget, closely
    assert len(voxel_downsample(near.cloud, 0.05)) < 0.15 * near_report.scene_points  # what the fixed voxel kept
    assert near_report.rrd_voxel_m > near_report.scene_voxel_m
    assert f"{near_report.scene_points} points" in (tmp_path / "near" / "README.md").read_text()


def _strings(value) -> list[str]:
    if isinstance(value, str):
        return [value]
    if isinstance(value, dict):
        return [s for v in value.values() for s in _strings(v)]
    if isinstance(value, (list, tuple)):
        return [s for v in value for s in _strings(v)]
    return []


def test_no_file_names_an_absolute_path_and_a_default_camera_is_said(shared, tmp_path):
    frame, _ = shared
    where = str(tmp_path / "inputs" / "kitti" / "calib.txt")
    calib = replace(frame.calib, source=where, is_metric=False)
    warning = f"{frame.name} has no calibration: using the default camera (give --calib for exact depth)"
    placed = replace(frame, calib=calib, calib_warning=warning, weights=str(tmp_path / "ckpt" / "last.pt"))
    report = write_share(tmp_path / "share", placed, QUICK)
    roots = {str(tmp_path), str(tmp_path.parent), "/tmp/", "/home/", "/work/"}
    for name in report.sizes:
        path = report.folder / name
        if name.endswith((".html", ".md")):
            text = path.read_text()
            assert not [r for r in roots if r in text], name
    messages, _ = embedded_scene((report.folder / SCENE_FILE).read_text())
    assert not [s for s in _strings(messages) if any(r in s for r in roots)]
    texts = []
    for chunk in RrdReader(report.folder / RRD_FILE).stream():
        batch = chunk.to_record_batch()
        for column in batch.columns:
            if "string" in str(column.type) or "utf8" in str(column.type):  # text, also inside lists and structs
                texts += _strings(column.to_pylist())
    assert any("calib.txt" in t for t in texts)  # the legend still names the file ...
    assert not [t for t in texts if any(r in t for r in roots)]  # ... by its folder and name only
    page = (report.folder / SCENE_FILE).read_text()
    readme = (report.folder / "README.md").read_text()
    assert "default camera" in page and "approximate" in page
    assert "**Default camera.**" in readme and "--calib" in readme
    assert "Default camera" not in (shared[1].folder / "README.md").read_text()  # a calibrated pair: no note


def test_sharing_again_keeps_a_readme_the_user_edited(shared, tmp_path):
    from mscv_viz.sinks.share import check_share_folder

    frame, _ = shared
    folder = tmp_path / "again"
    write_share(folder, frame, QUICK)
    check_share_folder(folder)  # untouched: may be shared again
    (folder / "README.md").write_text((folder / "README.md").read_text() + "\nmy notes for the meeting\n")
    with pytest.raises(InputError, match=r"README.md changed since --share wrote it; move your edited copy away"):
        write_share(folder, frame, QUICK)
    assert (folder / "README.md").read_text().endswith("my notes for the meeting\n")
    (folder / "README.md").unlink()
    write_share(folder, frame, QUICK)  # moved away: shared again


def test_a_pair_shown_at_a_reduced_scale_says_so_in_every_file(shared, tmp_path):
    from mscv_viz.diagnostics.frame import ShownScale

    frame, _ = shared
    H, W = frame.shape
    shown = ShownScale(0.25, (4 * H, 4 * W), (H, W), 292.0, 190.0, "the network", 4.0)
    said = shown.sentence()
    assert said == (
        f"shown and scored at 0.25 scale ({W} x {H} of {4 * W} x {4 * H}): its range (292 px) passes the network's "
        "190 px and the picture looks enlarged about 4x (docs/range.md)"
    )
    report = write_share(tmp_path / "share", replace(frame, shown_scale=shown), QUICK)
    readme = (report.folder / "README.md").read_text()
    assert f"**Reduced scale.** S{said[1:]}." in readme and readme.count(said[1:]) == 1
    page = (report.folder / SCENE_FILE).read_text()
    assert f"<b>reduced scale</b>: {html.escape(said)}" in page and page.count(html.escape(said)) == 1
    texts = {}
    for chunk in RrdReader(report.folder / RRD_FILE).stream():
        batch = chunk.to_record_batch()
        for column in batch.columns:
            if "utf8" in str(column.type) or "string" in str(column.type):
                texts.setdefault(str(chunk.entity_path), []).extend(_strings(column.to_pylist()))
    for entity in (E.description, E.metrics_table, E.scene_legend):  # about this pair, metrics, 3D legend
        assert any(said in t for t in texts["/" + entity.lstrip("/")]), entity


def test_the_shares_3d_legend_says_what_the_share_keeps_and_a_default_camera_is_named_once(shared, tmp_path):
    frame, report = shared
    legend = []
    for chunk in RrdReader(report.folder / RRD_FILE).stream():
        if str(chunk.entity_path) == "/" + E.scene_legend:
            for column in chunk.to_record_batch().columns:
                if "utf8" in str(column.type) or "string" in str(column.type):
                    legend += _strings(column.to_pylist())
    text = next(t for t in legend if "3-D scene" in t)
    assert "Viser and PLY" not in text and f"this share's {SCENE_FILE} has " in text
    assert "`python app.py` on the pair keeps every point" in text
    calib = replace(frame.calib, source="default: KITTI's camera, scaled to the image's width")
    warning = f"{frame.name} has no calibration: using the {calib.source}"
    readme = (
        write_share(tmp_path / "share", replace(frame, calib=calib, calib_warning=warning), QUICK).folder / "README.md"
    ).read_text()
    assert "the camera is a default one (KITTI's camera, scaled to the image's width)" in readme
    assert "(default:" not in readme
