"""`app.py --share DIR`: one pair as a folder that opens with nothing but a browser.

    scene.html      the Viser scene (clouds, the left camera with its image, legend, metrics),
                    recorded with Viser's scene serialiser and embedded in Viser's built client:
                    one self-contained page, no server needed, no request outside the file
    recording.rrd   the pair's stages for Rerun's viewer, with the default blueprint
    turntable.*     the cloud swinging about its median depth, for slides (GIF and JPEG stills)
    README.md       how to open each

Sizes stay small enough to e-mail (figures in docs/share.md): the clouds are voxel down-sampled
to a budget of points (`ShareOptions.scene_points`, `rrd_points`), the voxel fitted to the scene
(`pointcloud.fit_voxel`: millimetres on a 2 m Middlebury scene, centimetres on KITTI), the Viser
points stored as float16 (steps of 3 cm at 32-64 m, finer than the stereo depth's own there), and
the .rrd leaves the cost volumes out (11 MB each). No file names a path of the machine that wrote
it (`frame.without_absolute_paths`); a pair without calibration says its camera was a default one.
"""

from __future__ import annotations

import contextlib
import hashlib
import html
import io
import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mscv_viz.diagnostics.colors import KITTI_ERROR_BINS, KITTI_ERROR_COLORS, kitti_error_map, tint
from mscv_viz.diagnostics.frame import weights_label, without_absolute_paths
from mscv_viz.diagnostics.pointcloud import fit_voxel, voxel_downsample
from mscv_viz.errors import InputError
from mscv_viz.sinks.entities import ENTITIES as E
from mscv_viz.sinks.entities import scene_name
from mscv_viz.sinks.turntable import TurntableOptions, render_turntable, write_turntable

if TYPE_CHECKING:
    from mscv_viz.diagnostics.frame import FrameDiagnostics

SCENE_FILE = "scene.html"
RRD_FILE = "recording.rrd"
MARKER_FILE = ".mscv-share"  # lists what a share wrote, with each file's SHA-256: only those, unedited, are replaced
ERROR_CLOUD = scene_name(E.cloud_prediction) + "_error"  # a sibling: hiding one leaves the other
NO_GT_GREY = (110, 110, 110)


@contextlib.contextmanager
def _quiet_server():
    """Viser prints a URL banner whatever `verbose` says, and websockets logs its port: neither
    means anything to a person for a server that lives for one second."""
    socket_log = logging.getLogger("websockets")
    level = socket_log.level
    socket_log.setLevel(logging.WARNING)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            yield
    finally:
        socket_log.setLevel(level)


@dataclass(frozen=True)
class ShareOptions:
    """What goes into the shared folder, and how small."""

    scene_points: int = 160_000  # at most this many predicted points in scene.html (KITTI: 5-6 cm voxels)
    rrd_points: int = 80_000  # and in the .rrd's clouds (KITTI: about 10 cm voxels)
    scene_voxel_m: float | None = None  # a fixed voxel for scene.html in place of the budget (0: every point)
    rrd_voxel_m: float | None = None  # and for the .rrd
    volumes: bool = False  # keep the cost volumes in the .rrd (about 45 MB more for a KITTI pair)
    turntable: TurntableOptions = field(default_factory=TurntableOptions)


@dataclass
class ShareReport:
    """What `write_share` wrote: every file with its size."""

    folder: Path
    sizes: dict[str, int]  # path relative to the folder -> bytes
    scene_points: int
    seconds: float
    scene_voxel_m: float = 0.0  # the voxels of scene.html's and the .rrd's clouds
    rrd_voxel_m: float = 0.0

    @property
    def total_bytes(self) -> int:
        return sum(self.sizes.values())

    def summary(self) -> str:
        rows = [f"  {name:<24} {size / 1e6:6.2f} MB" for name, size in self.sizes.items()]
        return "\n".join(
            [
                f"wrote {self.folder}/ ({self.total_bytes / 1e6:.1f} MB, {self.seconds:.1f} s): "
                f"open {self.folder / SCENE_FILE} in a browser; README.md says how to open the rest",
                *rows,
            ]
        )


def _shrink(frame: FrameDiagnostics, voxel_m: float) -> FrameDiagnostics:
    """`frame` with its clouds in `voxel_m` voxels and points at least a voxel wide (no gaps)."""
    gt = frame.cloud_ground_truth
    return replace(
        frame,
        cloud=voxel_downsample(frame.cloud, voxel_m),
        cloud_ground_truth=voxel_downsample(gt, voxel_m) if gt is not None else None,
        point_size_m=max(frame.point_size_m, voxel_m),
    )


def shareable(frame: FrameDiagnostics) -> FrameDiagnostics:
    """`frame` as a shared file may tell it: every path it names (calibration, weights, the pair)
    cut to its folder and name, never this machine's absolute path."""
    calib = replace(frame.calib, source=without_absolute_paths(frame.calib.source))
    warning = without_absolute_paths(frame.calib_warning) if frame.calib_warning else None
    return replace(
        frame,
        name=without_absolute_paths(frame.name),
        pair=without_absolute_paths(frame.pair),
        calib=calib,
        calib_warning=warning,
        weights=weights_label(frame.weights),
    )


def _voxels(frame: FrameDiagnostics, options: ShareOptions) -> tuple[float, float]:
    """The voxel sides of scene.html's and the .rrd's clouds: as given, else the smallest that keeps
    the prediction's cloud (within its depth limit) to the budget, from the scene's point spacing."""
    shown = frame.cloud.subset(frame.cloud.depth <= frame.max_depth_m)
    start = frame.voxel_m if frame.voxel_m > 0 else 0.01
    scene = (
        options.scene_voxel_m if options.scene_voxel_m is not None else fit_voxel(shown, options.scene_points, start)
    )
    rrd = options.rrd_voxel_m if options.rrd_voxel_m is not None else fit_voxel(shown, options.rrd_points, start)
    return scene, rrd


def default_camera_note(frame: FrameDiagnostics) -> str | None:
    """What a share says when no calibration was given: the camera is a default one."""
    if not frame.calib_warning:
        return None
    return (
        "No calibration was given for this pair: the camera is a default one "
        f"({frame.calib.source.removeprefix('default: ')}), "
        "so depths and sizes in the scene are approximate"
        + ("" if frame.calib.is_metric else ", only up to scale")
        + "."
    )


def _length(metres: float, metric: bool) -> str:
    if not metric:
        return f"{metres:.3g} units"
    return f"{metres * 100:.2g} cm" if metres < 1 else f"{metres:.3g} m"


def _voxel_text(voxel: float, metric: bool) -> str:
    return _length(voxel, metric) + " voxels" if voxel > 0 else "every point"


def _error_colors(frame: FrameDiagnostics) -> np.ndarray:
    """The prediction cloud in the KITTI devkit's error colours (grey: no ground truth near)."""
    err = kitti_error_map(frame.prediction, frame.ground_truth)
    err[~err.any(axis=2)] = NO_GT_GREY
    return frame.cloud.colored_by(err)


def _markdown_tables_html(markdown: str) -> str:
    """The metrics' markdown (headings and pipe tables only) as HTML."""
    out, rows = [], []

    def flush() -> None:
        if rows:
            head, *body = rows
            out.append(
                "<table><tr>"
                + "".join(f"<th>{c}</th>" for c in head)
                + "</tr>"
                + "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in body)
                + "</table>"
            )
            rows.clear()

    for line in markdown.splitlines():
        if line.startswith("|"):
            cells = [html.escape(c.strip()) for c in line.strip("|").split("|")]
            if not all(set(c) <= {"-", ":"} for c in cells):
                rows.append(cells)
            continue
        flush()
        if line.startswith("#"):
            out.append(f"<p><b>{html.escape(line.lstrip('#').strip())}</b></p>")
    flush()
    return "".join(out)


def _metrics_markdown(frame: FrameDiagnostics) -> str:
    """The metrics' tables without the scale row: a share says the scale once, above them."""
    return replace(frame, shown_scale=None).metrics_markdown()


def _capitalised(text: str) -> str:
    return text[:1].upper() + text[1:]


def _legend_html(frame: FrameDiagnostics) -> str:
    """The page's overlay panel: what the scene's nodes are, the error palette, the metrics."""
    swatches = "".join(
        f'<span class="sw" style="background:rgb{tuple(int(c) for c in rgb)}" title="from {lo:g}"></span>'
        for lo, rgb in zip(KITTI_ERROR_BINS, KITTI_ERROR_COLORS)
    )
    rows = ["<li><b>prediction</b>: the predicted disparity back-projected, in the left image's colours</li>"]
    if frame.ground_truth is not None:
        rows.append(
            f"<li><b>prediction_error</b> (hidden): the KITTI devkit colours of min(|err| / 3 px, "
            f"20 |err| / d), 0 to 16 and over:<br>{swatches} grey: no ground truth near</li>"
        )
    if frame.cloud_ground_truth is not None:
        rows.append("<li><b>ground_truth</b> (hidden): the ground truth back-projected</li>")
    rows += [
        "<li>yellow frustum: the left camera, with its image</li>",
        "<li>show or hide a cloud: the scene-tree button (top right), world, points, its eye</li>",
        "<li>drag: orbit; right-drag: pan; wheel: zoom</li>",
    ]
    note = default_camera_note(frame)
    if note:
        rows.insert(0, f'<li class="warn"><b>default camera</b>: {html.escape(note)}</li>')
    if frame.shown_scale:
        rows.insert(0, f'<li class="warn"><b>reduced scale</b>: {html.escape(frame.shown_scale.sentence())}</li>')
    title = html.escape(f"{frame.name}: {frame.method}" + (" (UNTRAINED)" if frame.untrained else ""))
    return f"""<style>
#mscv-legend {{ position: fixed; left: 10px; bottom: 10px; z-index: 1000; max-width: 360px; max-height: 60vh;
  overflow: auto; background: rgba(20, 22, 28, 0.85); color: #e6e6e6; border-radius: 6px; padding: 6px 10px;
  font: 12px/1.4 system-ui, sans-serif; }}
#mscv-legend summary {{ cursor: pointer; font-weight: 600; }}
#mscv-legend ul {{ padding-left: 14px; margin: 4px 0; }}
#mscv-legend p {{ margin: 6px 0 2px; }}
#mscv-legend table {{ border-collapse: collapse; }}
#mscv-legend td, #mscv-legend th {{ padding: 0 8px 0 0; text-align: left; font-weight: normal; }}
#mscv-legend th {{ color: #999; }}
#mscv-legend .sw {{ display: inline-block; width: 10px; height: 10px; }}
#mscv-legend .warn {{ color: #ffcf40; }}
</style>
<details id="mscv-legend" open><summary>{title}</summary>
<ul>{"".join(rows)}</ul>
<details open><summary>metrics</summary>{_markdown_tables_html(_metrics_markdown(frame))}</details>
</details>
"""


def scene_html(frame: FrameDiagnostics) -> tuple[str, int]:
    """Viser's client with `frame`'s scene embedded (the live app's scene, recorded), and the number
    of prediction points in it."""
    from mscv_viz.sinks.viser_sink import ViserSink

    with _quiet_server():
        # A private server on a free port: it exists to be recorded (the camera in sight, with its image).
        sink = ViserSink("127.0.0.1", 0, camera_image=True, view="overview")
    try:
        sink.show(frame)
        if sink.pick_marker is not None:  # the live app's marker of the shown curves' pixel: no curves here
            sink.pick_marker.remove()
        scene = sink.server.scene
        keep = frame.cloud.depth <= frame.max_depth_m
        pred = scene.add_point_cloud(  # the same node as the app's, quantised for the file
            scene_name(E.cloud_prediction),
            points=frame.cloud.xyz[keep],
            colors=frame.cloud.rgb[keep],
            point_size=sink.state.point_size,
            precision="float16",
        )
        if frame.ground_truth is not None:
            scene.add_point_cloud(
                ERROR_CLOUD,
                points=frame.cloud.xyz[keep],  # byte-identical: the serialiser stores it once
                colors=_error_colors(frame)[keep],
                point_size=sink.state.point_size,
                precision="float16",
                visible=False,
            )
        gt = frame.cloud_ground_truth
        if gt is not None:
            scene.add_point_cloud(
                scene_name(E.cloud_ground_truth),
                points=gt.xyz,
                colors=tint(gt.rgb),  # tinted as in the live app: shown over the prediction, it reads apart
                point_size=sink.state.point_size,
                precision="float16",
                visible=False,
            )
        page = sink.server.get_scene_serializer().as_html(dark_mode=True)
        return page.replace("</body>", _legend_html(frame) + "</body>", 1), len(pred.points)
    finally:
        with _quiet_server():
            sink.stop()


def _readme(frame: FrameDiagnostics, options: ShareOptions, points: int, voxels: tuple[float, float]) -> str:
    import rerun

    volumes = (
        "with the cost volumes"
        if options.volumes
        else "the cost volumes left out: about 11 MB each, `python app.py` on the pair shows them"
    )
    weights = f" (`{weights_label(frame.weights)}`)" if frame.method == "mscvnet" else ""
    version = rerun.__version__
    metric = frame.calib.is_metric
    scene_voxel, rrd_voxel = (_voxel_text(v, metric) for v in voxels)
    rows = [
        ("file", "what", "how to open"),
        ("---", "---", "---"),
        (
            f"`{SCENE_FILE}`",
            f"the 3D scene: predicted cloud ({points} points, {scene_voxel}), the left "
            "camera with its image, the legend and the metrics",
            f"double-click it, or serve the folder (`python3 -m http.server 8000`, then "
            f"http://localhost:8000/{SCENE_FILE}); a recent Chrome, Firefox, Edge or Safari; it loads nothing "
            "from the network",
        ),
        (
            f"`{RRD_FILE}`",
            f"every stage of the pair for Rerun {version} ({volumes}), on its tabs (the default blueprint); "
            f"clouds in {rrd_voxel}",
            f"`pip install rerun-sdk=={version}` and `rerun {RRD_FILE}`, or drag the file onto the web viewer "
            f"of that version, https://app.rerun.io/version/{version}/ (the file stays in your browser)",
        ),
        (
            "`turntable.gif`",
            f"the cloud swinging {options.turntable.yaw_deg:g} degrees either side, for slides",
            "drop it into a slide; `turntable_*.jpg` are stills",
        ),
    ]
    table = "\n".join("| " + " | ".join(r) + " |" for r in rows)
    note = default_camera_note(frame)
    camera = f"\n**Default camera.** {note} Give the calibration (`--calib`) for metric depth.\n" if note else ""
    if frame.shown_scale:
        camera = f"\n**Reduced scale.** {_capitalised(frame.shown_scale.sentence())}.\n" + camera
    return f"""# {frame.name}: {frame.method}{weights}

Written by `python app.py --share`. Nothing here needs Python.
{camera}

{table}

In the scene, the scene-tree button at the top right lists the nodes: under world, points, the
error-coloured cloud and the ground-truth cloud are there, hidden; click an eye to show one. Drag to
orbit, right-drag to pan, wheel to zoom. The panel at the bottom left is the legend and the metrics.

## Metrics

{_metrics_markdown(frame)}
"""


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _written(folder: Path) -> dict[str, str | None]:
    """An earlier share's MARKER_FILE: name -> the SHA-256 it wrote (None: an older marker without)."""
    marker = folder / MARKER_FILE
    if not marker.is_file():
        return {}
    out: dict[str, str | None] = {}
    for line in marker.read_text().splitlines():
        name, _, digest = line.strip().partition(" ")
        if name:
            out[name] = digest.strip() or None
    return out


def check_share_folder(folder: str | Path) -> None:
    """InputError unless `folder` is new, empty, or an earlier share (its MARKER_FILE lists every
    file in it that the share would replace, with its digest): a share never replaces a file it
    did not write, nor one of its own that was edited since (a README with the user's notes)."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"--share {folder}: a file of that name exists; give a folder")
    if not folder.is_dir():
        return
    ours = _written(folder)
    foreign = sorted(p.name for p in folder.iterdir() if p.name != MARKER_FILE and p.name not in ours)
    clash = [n for n in foreign if n in (SCENE_FILE, RRD_FILE, "README.md") or n.startswith("turntable")]
    if clash or (foreign and not ours):
        shown = ", ".join((clash or foreign)[:4]) + (" ..." if len(clash or foreign) > 4 else "")
        raise InputError(
            f"--share {folder}: the folder holds files --share did not write ({shown}); "
            "give a new or empty folder, or an earlier share"
        )
    edited = sorted(
        n for n, digest in ours.items() if digest and (folder / n).is_file() and _digest(folder / n) != digest
    )
    if edited:
        raise InputError(
            f"--share {folder}: {', '.join(edited)} changed since --share wrote {'them' if len(edited) > 1 else 'it'}; "
            "move your edited copy away (or delete it) to share again here, or give a new folder"
        )


def write_share(folder: str | Path, frame: FrameDiagnostics, options: ShareOptions | None = None) -> ShareReport:
    """Write the shared folder of one pair (see the module docstring) into a new or empty folder
    or an earlier share (`check_share_folder`)."""
    from mscv_viz.sinks.rerun_sink import RerunSink

    options = options or ShareOptions()
    folder = Path(folder)
    t0 = time.perf_counter()
    check_share_folder(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"--share {folder}: cannot write here ({e.strerror or e})") from None
    frame = shareable(frame)
    voxels = _voxels(frame, options)
    small = _shrink(frame, voxels[0])
    page, points = scene_html(small)
    (folder / SCENE_FILE).write_text(page, encoding="utf-8")

    kept = (
        f"this share's {SCENE_FILE} has {_voxel_text(voxels[0], frame.calib.is_metric)}; "
        "`python app.py` on the pair keeps every point"
    )
    sink = RerunSink(folder / RRD_FILE, cloud_voxel_m=voxels[1], kept_clouds=kept)
    try:
        sink.log_frame(0, frame if options.volumes else replace(frame, volumes=[]))
        sink.finish_file()
    finally:
        sink.abort()

    turntable = options.turntable
    if turntable.splat_m is None:  # splats two voxels wide: the cloud reads as surfaces, at any scale
        turntable = replace(turntable, splat_m=2.0 * (voxels[0] or small.voxel_m))
    frames = render_turntable(small.cloud.xyz, small.cloud.rgb, turntable)
    written = write_turntable(folder, frames, turntable)
    (folder / "README.md").write_text(_readme(frame, options, points, voxels), encoding="utf-8")
    names = [SCENE_FILE, RRD_FILE, *(p.name for p in written), "README.md"]
    (folder / MARKER_FILE).write_text("".join(f"{n} {_digest(folder / n)}\n" for n in names))
    sizes = {n: (folder / n).stat().st_size for n in names}
    return ShareReport(folder, sizes, points, time.perf_counter() - t0, *voxels)


class ShareFolders:
    """The `Sink` of `--share`: each pair's shared folder at `folder_of(index)`, its summary printed."""

    def __init__(self, folder_of, options: ShareOptions | None = None):
        self.folder_of, self.options = folder_of, options
        self.reports: list[ShareReport] = []

    def log(self, index: int, frame: FrameDiagnostics) -> None:
        report = write_share(self.folder_of(index), frame, self.options)
        print(report.summary())
        self.reports.append(report)

    def close(self) -> list[ShareReport]:
        return self.reports
