"""The app behind `python app.py`: its flags, the pairs it shows, and the serving loop that feeds
the pipeline's records to the sinks (an .rrd, Rerun's web viewer, the Viser scene, PLY files).
"""

from __future__ import annotations

import argparse
import logging
import time
from collections.abc import Sequence
from pathlib import Path

from mscv_viz import flags
from mscv_viz.datasets import SAMPLE_ROOT
from mscv_viz.datasets.crop import crop_sample
from mscv_viz.datasets.sample import StereoSample
from mscv_viz.diagnostics.frame import FrameDiagnostics
from mscv_viz.errors import InputError
from mscv_viz.methods import VIEWER_METHODS
from mscv_viz.pipeline import Pipeline, ViewerOptions, check_pixels

log = logging.getLogger(__name__)


class _OneLineParser(argparse.ArgumentParser):
    """Usage errors as one line on stderr and exit code 2 (argparse prints the whole usage)."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def parse_pixel(text: str) -> tuple[int, int]:
    """'X,Y' -> (x, y) integers; InputError otherwise."""
    try:
        x, y = (int(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"--pixel {text!r}: expected X,Y integers such as 600,300") from None
    return x, y


def _pixel(text: str) -> tuple[int, int]:
    try:
        return parse_pixel(text)
    except InputError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _indices(text: str) -> frozenset[int]:
    try:
        return frozenset(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected pair indices such as 0,3,7") from None


def file_stem(name: str) -> str:
    """A sample name as a file name: 'kitti2015/training/000000_10' -> 'kitti2015-training-000000_10'."""
    return "".join(c if c.isalnum() or c in "._-" else "-" for c in name.strip("/")).strip("-") or "pair"


def build_parser(prog: str = "app.py") -> argparse.ArgumentParser:
    p = _OneLineParser(
        prog=prog,
        description="Show every stage of MSCVNet (or SGBM) on a stereo pair in Rerun and Viser, with Open3D "
        "point clouds. No arguments: the bundled KITTI 2015 sample with the default weights (on a CPU the lighter "
        "network), served on 127.0.0.1 until Ctrl-C.",
    )
    _pair_flags(p)
    _dataset_flags(p)
    _method_flags(p)
    _diagnostics_flags(p)
    _outputs_flags(p)
    _serving_flags(p)
    p.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    p.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    return p


def _pair_flags(p: argparse.ArgumentParser) -> None:
    """Flags of input: one pair (images, truth, calibration)."""
    g = p.add_argument_group("input: one pair")
    flags.add_pair_flags(g)
    flags.add_ground_truth_flags(g)
    g.add_argument(
        "--calib",
        type=Path,
        help="calibration file (KITTI calib_cam_to_cam / calib, Middlebury calib.txt); default: "
        "a stated default camera, with a warning",
    )


def _dataset_flags(p: argparse.ArgumentParser) -> None:
    """Flags of input: a dataset's pairs."""
    g = p.add_argument_group("input: a dataset")
    flags.add_dataset_flags(g)
    g.add_argument("--index", type=int, default=0, help="pair to show (default 0)")
    g.add_argument("--all", action="store_true", help="every pair of the dataset, on the 'frame' timeline")
    g.add_argument(
        "--volumes-for",
        type=_indices,
        default=None,
        metavar="I,J,...",
        help="with --all: log the cost volumes (~45 MB a KITTI pair) only for these pair indices; every pair "
        "keeps its metrics, images and curves on the timeline",
    )
    g.add_argument(
        "--rrd-per-pair",
        action="store_true",
        help="with --all: one recording per pair, DIR/<dataset>/<pair>.rrd, instead of one file for all",
    )
    g.add_argument(
        "--crop",
        type=flags.size,
        default=None,
        metavar="HxW",
        help="use the bottom-centre HxW window of each pair (fast previews)",
    )


def _method_flags(p: argparse.ArgumentParser) -> None:
    """Flags of the method whose stages are shown, or two to compare."""
    g = p.add_argument_group("method")
    flags.add_method_flag(g, VIEWER_METHODS, "whose stages to show: ")
    flags.add_model_flags(g)
    flags.add_range_flag(g)
    g.add_argument(
        "--compare",
        default=None,
        metavar="A,B",
        help="two methods side by side instead of --method: names, weights names, checkpoint paths or "
        "METHOD@WEIGHTS (docs/compare.md); B's cost curves at A's pixels",
    )


def _diagnostics_flags(p: argparse.ArgumentParser) -> None:
    """Flags of the cost curves' pixels, the mask and the point clouds."""
    g = p.add_argument_group("diagnostics")
    g.add_argument(
        "--pixel",
        type=_pixel,
        action="append",
        default=[],
        metavar="X,Y",
        help="full-resolution pixel whose cost curves to show (repeatable); default: the worst errors",
    )
    g.add_argument("--worst", type=int, default=3, help="how many worst-error pixels when no --pixel (default 3)")
    g.add_argument(
        "--mask-row",
        type=int,
        default=None,
        metavar="Y",
        help="image row of the discontinuity mask's profile (paper, figure 3); default: the row with most mask pixels",
    )
    g.add_argument(
        "--mask-eps",
        type=float,
        default=1.0,
        help="discontinuity mask threshold eps, px (default 1, the paper's; Viser has a slider)",
    )
    g.add_argument(
        "--max-depth",
        type=float,
        default=None,
        help="clip point clouds at this depth, m (default: fitted, the nearer of the 98th percentile and 3 x "
        "the median of the scene's depths)",
    )
    g.add_argument(
        "--keep-sky",
        action="store_true",
        help="keep the sky in the point clouds (default: textureless pixels connected to the top are left out)",
    )
    g.add_argument(
        "--cloud-filled",
        action="store_true",
        help="point clouds also show the pixels MSCVNet's left-right check filled (default: only checked ones)",
    )
    g.add_argument(
        "--no-volumes",
        action="store_true",
        help="do not log the cost volumes as tensors (saves ~45 MB per KITTI pair)",
    )


def _outputs_flags(p: argparse.ArgumentParser) -> None:
    """Flags of the files written."""
    g = p.add_argument_group("outputs")
    g.add_argument(
        "--outputs",
        type=Path,
        default=Path("outputs"),
        metavar="DIR",
        help="folder of the default outputs: the .rrd and the PLY files Viser's 'save PLY' writes (default outputs/)",
    )
    g.add_argument(
        "--rrd",
        type=Path,
        default=None,
        help="Rerun recording to write (default DIR/<pair>.rrd; with --all DIR/<dataset>.rrd)",
    )
    g.add_argument(
        "--ply",
        type=Path,
        default=None,
        help="also write the predicted cloud as PLY here, Y up (docs/viewer.md; with --all: a folder, one "
        "<pair>.ply each)",
    )
    g.add_argument("--voxel-size", type=float, default=0.0, help="voxel down-sampling of the PLY, m (0: off)")
    g.add_argument(
        "--remove-outliers",
        action="store_true",
        help="statistical outlier removal (20 neighbours, 2 std) before writing the PLY",
    )
    g.add_argument(
        "--rerun-voxel",
        type=float,
        default=None,
        help="voxel size of the clouds in the .rrd, m (default: fitted to the scene's point spacing; 0 = every point)",
    )
    g.add_argument(
        "--share",
        type=Path,
        default=None,
        metavar="DIR",
        help="also write the pair as a folder that opens with only a browser: the Viser scene as one "
        "HTML page, a small .rrd, a turntable GIF and a README (docs/share.md); several pairs: one sub-folder "
        "each. DIR must be new, empty or an earlier share: files --share did not write are never replaced",
    )


def _serving_flags(p: argparse.ArgumentParser) -> None:
    """Flags of the Rerun and Viser servers."""
    g = p.add_argument_group("serving")
    g.add_argument("--no-serve", action="store_true", help="log, write the files and exit (no servers)")
    g.add_argument(
        "--host",
        default="127.0.0.1",
        help="address the servers bind (default 127.0.0.1; 0.0.0.0 exposes them to the network)",
    )
    g.add_argument("--viser-port", type=int, default=8080, help="Viser port (default 8080; a busy one: the next)")
    g.add_argument("--grpc-port", type=int, default=9876, help="Rerun gRPC server port (default 9876)")
    g.add_argument("--web-port", type=int, default=9090, help="Rerun web viewer port (default 9090)")


def viewer_options(args) -> ViewerOptions:
    """The pipeline's options from the parsed flags (InputError for values no pair can use)."""
    if args.worst < 1 and not args.pixel:
        raise InputError(f"--worst {args.worst}: must be at least 1")
    if args.mask_eps <= 0:
        raise InputError(f"--mask-eps {args.mask_eps}: must be positive")
    if args.max_depth is not None and args.max_depth <= 0:
        raise InputError(f"--max-depth {args.max_depth}: must be positive")
    return ViewerOptions(
        method=args.method,
        weights=args.weights,
        device=args.device,
        precision=args.precision,
        pixels=tuple(args.pixel),
        num_pixels=args.worst,
        max_depth_m=args.max_depth,
        drop_sky=not args.keep_sky,
        cloud_filled=args.cloud_filled,
        log_volumes=not args.no_volumes,
        mask_row=args.mask_row,
        mask_eps=args.mask_eps,
        max_disparity=args.max_disparity,
    )


def _one_pair(args) -> StereoSample:
    from mscv_viz.datasets.calibration import read_calib
    from mscv_viz.datasets.sample import pair_name
    from mscv_viz.io.disparity import read_disparity
    from mscv_viz.io.images import read_pair

    if args.left is None or args.right is None:
        raise InputError("--left and --right go together: give both images of the pair")
    left, right = read_pair(args.left, args.right)
    gt = None
    if args.gt is not None:
        gt = read_disparity(args.gt, scale=args.gt_scale)
        if gt.shape != left.shape[:2]:
            raise InputError(
                f"{args.gt}: ground truth is {gt.shape[1]}x{gt.shape[0]}, the images are "
                f"{left.shape[1]}x{left.shape[0]}"
            )
    calib = read_calib(args.calib) if args.calib is not None else None
    return StereoSample(
        name=pair_name(args.left),
        left=left,
        right=right,
        disparity=gt,
        calib=calib,
        left_path=args.left,
        right_path=args.right,
    )


class SelectedPairs:
    """The pairs the app shows: `names`, `len()`, `sample(i)`, and the metric family `dataset`."""

    def __init__(self, args):
        from mscv_viz.datasets import open_dataset

        self.crop = args.crop
        if args.left is not None or args.right is not None:
            if args.dataset or args.root:
                raise InputError("give either --left/--right or --dataset/--root, not both")
            self._single = _one_pair(args)
            self.ds, self.dataset, self.names = None, "pairs", [self._single.name]
            self.selected = [0]
            return
        if args.gt is not None or args.calib is not None:
            raise InputError("--gt and --calib go with --left/--right (datasets bring their own)")
        if (args.dataset is None) != (args.root is None):
            raise InputError("--dataset and --root go together")
        name, root = (args.dataset, args.root) if args.dataset else ("kitti2015", SAMPLE_ROOT)
        self.ds = open_dataset(name, root, args.split)
        self.dataset = name
        self.names = list(self.ds.names)
        if args.all:
            self.selected = list(range(len(self.ds)))
        elif not 0 <= args.index < len(self.ds):
            raise InputError(f"--index {args.index}: {root} has {len(self.ds)} pairs (0..{len(self.ds) - 1})")
        else:
            self.selected = [args.index]

    def __len__(self) -> int:
        return len(self.names)

    def sample(self, i: int) -> StereoSample:
        s = self._single if self.ds is None else self.ds[i]
        return crop_sample(s, *self.crop) if self.crop else s


def ensure_writable(folder: Path) -> None:
    """Make `folder` (and its parents) and prove a file can be written there; InputError if not."""
    import tempfile

    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as e:
        raise InputError(
            f"{folder}: cannot write outputs here ({e.strerror or e}); choose another with --outputs"
        ) from None


MAP_BYTES_PER_PIXEL = 18  # the images and maps of a pair in an .rrd (KITTI 000000: 8.3 MB for 466 k px)
CLOUD_BYTES_PER_POINT = 15  # a Points3D point: xyz float32 and RGB
CLOUD_SHARE = (0.2, 1.0)  # of the pixels, the points the .rrd's fitted voxels keep: KITTI 0.6, Middlebury 0.9


def projected_rrd_bytes(height: int, width: int, method: str, volumes: bool) -> tuple[int, int]:
    """(low, high) bytes one pair adds to an .rrd: the uint8 volumes (MSCVNet: four of 96
    disparities at 1/2 and one of 48 at 1/4; SGBM: two at 1/2), MAP_BYTES_PER_PIXEL for the
    images and maps, and the cloud, whose size only the scene decides (CLOUD_SHARE of the pixels
    as points): the single figure of 18 bytes a pixel left the clouds out and projected 50 MB
    where 71 MB were written."""
    h2, w2, h4, w4 = -(-height // 2), -(-width // 2), -(-height // 4), -(-width // 4)
    volume = (4 * 96 * h2 * w2 + 48 * h4 * w4) if method == "mscvnet" else 2 * 96 * h2 * w2
    base = MAP_BYTES_PER_PIXEL * height * width + (volume if volumes else 0)
    low, high = (round(base + share * height * width * CLOUD_BYTES_PER_POINT) for share in CLOUD_SHARE)
    return low, high


# How the summary line names the pipeline's steps: "volumes" is the views computed from the volumes
# (WTA maps, epipolar slices, cost curves), which --no-volumes still shows; it logs no volume.
STEP_NAMES = {"volumes": "volume views", "why": "why wrong"}


def _gigabytes(low: int, high: int) -> str:
    """A projected range in MB or GB, as a person reads it."""
    if high < 1e9:
        return f"{low / 1e6:.0f}-{high / 1e6:.0f} MB"
    return f"{low / 1e9:.2f}-{high / 1e9:.2f} GB"


def _ssh_hint(host: str, ports: Sequence[int]) -> str:
    forwards = " ".join(f"-L {p}:127.0.0.1:{p}" for p in ports)
    return (
        f"remote box? tunnel the ports, then open the URLs on your laptop:\n  ssh -N {forwards} <user>@<this machine>"
    )


def run_app(args) -> int:
    """What `python app.py` does with parsed arguments: log the selected pairs to the .rrd (and
    the PLY files), then, unless --no-serve, serve them until Ctrl-C."""
    from mscv_viz.sinks import Sink
    from mscv_viz.sinks.open3d_sink import CleanupOptions, PlyFiles
    from mscv_viz.sinks.rerun_sink import RerunFiles, RerunServer

    if args.compare is not None:
        return run_compare(args)
    options = viewer_options(args)
    inputs = SelectedPairs(args)
    cleanup = CleanupOptions(voxel_m=args.voxel_size, outlier_neighbors=20 if args.remove_outliers else 0)
    multi = len(inputs.selected) > 1
    first_name = inputs.names[inputs.selected[0]]
    rrd = args.rrd or args.outputs / (f"{file_stem(inputs.dataset)}.rrd" if multi else f"{file_stem(first_name)}.rrd")
    if rrd.suffix != ".rrd":
        raise InputError(f"--rrd {rrd}: a Rerun recording must end in .rrd")
    share_of = (lambda i: args.share / file_stem(inputs.names[i])) if multi else (lambda i: args.share)  # noqa: E731
    if args.share is not None:  # refused before any work, not after it
        _check_share_folders(share_of, inputs.selected)
    if args.ply is not None and not multi and args.ply.suffix.lower() != ".ply":
        raise InputError(f"--ply {args.ply}: must end in .ply")

    def ply_path(frame: FrameDiagnostics) -> Path:
        if args.ply is None:
            return args.outputs / f"{file_stem(frame.pair)}.ply"
        return args.ply / f"{file_stem(frame.pair)}.ply" if multi else args.ply

    def rrd_of(i: int) -> Path:
        return rrd if not args.rrd_per_pair else rrd.with_suffix("") / f"{file_stem(inputs.names[i])}.rrd"

    # Everything that can be refused is refused before the model loads or a pair is computed.
    H, W = inputs.sample(inputs.selected[0]).shape
    check_pixels(options.pixels, (H, W))
    if options.mask_row is not None and not 0 <= options.mask_row < H:
        raise InputError(f"--mask-row {options.mask_row}: outside the image's rows 0..{H - 1}")
    folders = {rrd_of(inputs.selected[0]).parent, args.outputs if args.ply is None else None}
    if args.ply is not None:
        folders.add(args.ply if multi else args.ply.parent)
    for folder in folders - {None}:
        ensure_writable(folder)
    if multi:
        _print_projected_size(args, len(inputs.selected), (H, W), rrd)

    pipeline = Pipeline(options)
    rerun_server = viser_sink = rerun = None
    try:
        if not args.no_serve:
            from mscv_viz.sinks.viser_sink import ViserSessions

            rerun_server = RerunServer(args.host, args.grpc_port, args.web_port)
            viser_sink = ViserSessions(
                args.host, args.viser_port, pair_names=inputs.names, ply_path=ply_path, cleanup=cleanup
            )
            _announce_servers(args, rerun_server, viser_sink)
        grpc = rerun_server.grpc_url if rerun_server else None
        rerun = RerunFiles(rrd_of, grpc, per_pair=args.rrd_per_pair, cloud_voxel_m=args.rerun_voxel)
        sinks: dict[str, Sink] = {"rerun": rerun}  # name -> output; the names time them in the summary line
        if args.ply is not None:
            sinks["ply"] = PlyFiles(ply_path, cleanup)
        if args.share is not None:  # every selected pair, each in its own folder when there are several
            from mscv_viz.sinks.share import ShareFolders

            sinks["share"] = ShareFolders(share_of)
        if viser_sink is not None:
            sinks["viser"] = viser_sink

        def compute(i: int) -> FrameDiagnostics:
            volumes = args.volumes_for is None or i in args.volumes_for
            frame = pipeline.run(inputs.sample(i), inputs.dataset, log_volumes=volumes and not args.no_volumes)
            frame.pair = inputs.names[i]
            return frame

        t0 = time.perf_counter()
        timings: dict[str, float] = {}
        for i in _progress(inputs, multi, inputs.dataset):
            frame = compute(i)
            for name, sink in sinks.items():
                t = time.perf_counter()
                sink.log(i, frame)
                frame.timings[name] = time.perf_counter() - t
            for k, v in frame.timings.items():
                timings[k] = timings.get(k, 0.0) + v
        written = rerun.close()
        pairs = first_name if not multi else f"{len(inputs.selected)} pairs ({first_name}, ...)"
        _print_written(written, pairs, time.perf_counter() - t0, timings, args.no_volumes)

        def provider(i: int) -> FrameDiagnostics:  # the pair chosen in a Viser tab, logged to Rerun once
            frame = compute(i)
            rerun.log(i, frame)
            return frame

        return _serve(viser_sink, provider)
    except KeyboardInterrupt:
        print("app: stopped")
        return 0
    finally:
        _shut_down(rerun, viser_sink, rerun_server)


def _check_share_folders(share_of, pairs) -> None:
    from mscv_viz.sinks.share import check_share_folder

    for i in pairs:
        check_share_folder(share_of(i))


def _print_projected_size(args, pairs: int, size: tuple[int, int], rrd: Path) -> None:
    """The console's projection of a multi-pair recording's size, and a warning past 2 GB."""
    H, W = size
    per_pair = projected_rrd_bytes(H, W, args.method, not args.no_volumes)
    bare = projected_rrd_bytes(H, W, args.method, False)
    with_volumes = 0 if args.no_volumes else pairs if args.volumes_for is None else len(args.volumes_for)
    low, high = (with_volumes * v + (pairs - with_volumes) * b for v, b in zip(per_pair, bare))
    print(
        f"app: projected size: {pairs} pairs x {per_pair[0] / 1e6:.0f}-{per_pair[1] / 1e6:.0f} MB"
        + ("" if args.no_volumes else f" ({bare[0] / 1e6:.0f}-{bare[1] / 1e6:.0f} MB without volumes)")
        + f" = {_gigabytes(low, high)} (the clouds' share depends on the scenes)"
        + (" in one file per pair" if args.rrd_per_pair else f" in {rrd}")
    )
    if high > 2e9:
        print(
            "app: warning: that is a large recording: --volumes-for I,J logs the volumes of chosen pairs only, "
            "--no-volumes none, --rrd-per-pair writes one file a pair"
        )


def _print_written(written: list[Path], pairs: str, elapsed: float, timings: dict, no_volumes: bool) -> None:
    """The console's summary line: what was written, its size, and where the time went."""
    size_mb = sum(p.stat().st_size for p in written) / 1e6
    steps = ", ".join(f"{STEP_NAMES.get(k, k)} {v:.1f} s" for k, v in timings.items())
    if no_volumes:
        steps += "; volumes not logged"
    where = written[0] if len(written) == 1 else f"{len(written)} recordings in {written[0].parent}"
    print(f"wrote {where} ({size_mb:.1f} MB): {pairs} in {elapsed:.1f} s ({steps})")


def _progress(inputs, multi: bool, what: str):
    """The selected pair indices, with a progress bar over several."""
    if not multi:
        return inputs.selected
    from tqdm import tqdm

    return tqdm(inputs.selected, desc=f"{what} pairs", unit="pair")


def _serve(viser_sink, provider) -> int:
    """Serve the Viser tabs until Ctrl-C (nothing to serve with --no-serve)."""
    if viser_sink is None:
        return 0
    print("serving: Ctrl-C to stop")
    viser_sink.serve_forever(provider)
    return 0


def run_compare(args) -> int:
    """`python app.py --compare A,B`: both methods on each selected pair (B's cost curves at A's
    pixels), logged side by side with their comparison to the .rrd and, unless --no-serve, served
    (Viser with a method switch). Over several pairs, the per-pair table is logged and printed."""
    from mscv_viz.pipeline import new_run

    new_run()
    from dataclasses import replace

    from mscv_viz.comparison import ComparisonTable, score_pair
    from mscv_viz.diagnostics.frame_comparison import compare_frames
    from mscv_viz.sinks.comparison_views import ComparisonRerunSink, method_names
    from mscv_viz.sinks.rerun_sink import RerunServer

    specs = _compare_specs(args)
    labels = (specs[0].label, specs[1].label)
    options = viewer_options(args)
    inputs = SelectedPairs(args)
    multi = len(inputs.selected) > 1
    stem = file_stem(inputs.dataset if multi else inputs.names[inputs.selected[0]])
    rrd = args.rrd or args.outputs / f"{stem}-{'-vs-'.join(method_names(*labels))}.rrd"
    if rrd.suffix != ".rrd":
        raise InputError(f"--rrd {rrd}: a Rerun recording must end in .rrd")
    pipelines = [Pipeline(replace(options, method=s.method, weights=s.weights)) for s in specs]
    tables: dict[str, ComparisonTable] = {}

    def compare(i: int):
        sample = inputs.sample(i)
        a = pipelines[0].run(sample, inputs.dataset)
        pipelines[1].options = replace(options, method=specs[1].method, weights=specs[1].weights,
                                       pixels=tuple((p.x, p.y) for p in a.curves) or options.pixels)  # fmt: skip
        b = pipelines[1].run(sample, inputs.dataset)
        b.curves = [replace(cb, kind=f"A's pixel: {ca.kind}") for ca, cb in zip(a.curves, b.curves)]
        a.pair = b.pair = inputs.names[i]
        shared = (min(a.disparity_range[0], b.disparity_range[0]), max(a.disparity_range[1], b.disparity_range[1]))
        a.disparity_range = b.disparity_range = shared  # one colour scale for both methods' disparities
        scored = score_pair(a.dataset, sample, a.prediction, b.prediction, a.timings["method"], b.timings["method"])
        tables.setdefault(a.dataset, ComparisonTable(a.dataset)).add(scored)
        return compare_frames(a, b, sample, *labels)

    rerun_server = viser_sink = sink = None
    try:
        if not args.no_serve:
            from mscv_viz.sinks.comparison_views import ComparisonViserSink
            from mscv_viz.sinks.viser_sink import ViserSessions

            rerun_server = RerunServer(args.host, args.grpc_port, args.web_port)
            names = method_names(*labels)

            def ply_path(f) -> Path:  # "save PLY" of A's or B's cloud (whichever tab shows it): one file each
                shown_b = any(v.comparison is not None and f is v.comparison.b for v in viser_sink.views.values())
                return args.outputs / f"{file_stem(f.pair)}-{names[1] if shown_b else names[0]}.ply"

            viser_sink = ViserSessions(
                args.host,
                args.viser_port,
                ComparisonViserSink,
                pair_names=inputs.names,
                ply_path=ply_path,
                labels=labels,
            )
            _announce_servers(args, rerun_server, viser_sink)
        grpc = rerun_server.grpc_url if rerun_server else None
        sink = ComparisonRerunSink(rrd, grpc, labels=labels, dataset=multi, cloud_voxel_m=args.rerun_voxel)
        sinks = [sink] + ([viser_sink] if viser_sink is not None else [])
        logged: set[int] = set()
        t0 = time.perf_counter()
        for i in _progress(inputs, multi, f"{inputs.dataset}, {' vs '.join(labels)}"):
            c = compare(i)
            for s in sinks:
                s.log(i, c)
            logged.add(i)
            if not multi:
                print(f"{c.a.pair}: A = {labels[0]}, B = {labels[1]}\n{c.metrics_markdown()}")
        if multi:
            table = next(iter(tables.values()))
            sink.log_pairs(table.markdown(*labels))
            print(table.markdown(*labels))
        path = sink.close()
        size_mb = path.stat().st_size / 1e6
        print(f"wrote {path} ({size_mb:.1f} MB): {len(inputs.selected)} pair(s) in {time.perf_counter() - t0:.1f} s")

        def provider(i: int):  # the pair chosen in a Viser tab, logged to Rerun once
            c = compare(i)
            if i not in logged:
                sink.log(i, c)
                logged.add(i)
            return c

        return _serve(viser_sink, provider)
    except KeyboardInterrupt:
        print("app: stopped")
        return 0
    finally:
        _shut_down(sink, viser_sink, rerun_server)


def _compare_specs(args):
    """The two methods of --compare, refused (InputError) with a flag that applies to one method."""
    from mscv_viz.comparison import parse_compare

    specs = parse_compare(args.compare)
    for s in specs:
        if s.method not in VIEWER_METHODS:
            raise InputError(f"--compare {s.label}: app.py shows the stages of {', '.join(VIEWER_METHODS)} only")
    if args.weights is not None:
        raise InputError("--compare names each method's weights itself (METHOD@WEIGHTS): drop --weights")
    for flag, value in (("--share", args.share), ("--ply", args.ply)):
        if value is not None:
            raise InputError(f"{flag} writes one method's scene: drop it or --compare")
    for flag, value in (("--volumes-for", args.volumes_for), ("--rrd-per-pair", args.rrd_per_pair or None)):
        if value is not None:
            raise InputError(f"{flag} is not supported with --compare (use --no-volumes, one recording)")
    return specs


def _announce_servers(args, rerun_server, viser_sink) -> None:
    """The URLs to open and an ssh hint; a note when Viser took another port than --viser-port, a
    warning when the servers listen beyond this machine."""
    if viser_sink.port != args.viser_port:
        print(f"app: port {args.viser_port} is in use: Viser uses port {viser_sink.port} instead")
    print(f"Rerun web viewer: {rerun_server.web_url}")
    print(f"Viser 3D scene:   {viser_sink.url}")
    print(_ssh_hint(args.host, (viser_sink.port, rerun_server.web_port, rerun_server.grpc_port)))
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        print(f"app: warning: the servers listen on {args.host}: anyone who can reach it sees the data")


def _shut_down(sink, viser_sink, rerun_server) -> None:
    """Stop whatever of the three a run started: the Rerun sink (disconnects; removes a temporary
    .rrd that was not finished), the Viser server and the Rerun server."""
    if sink is not None:
        sink.abort()
    if viser_sink is not None:
        viser_sink.stop()
    if rerun_server is not None:
        rerun_server.stop()
