"""`mscv`: predict, stages, eval and train from the command line (also `python -m mscv_viz`).

Errors the user can fix (MscvError) print one line on stderr and exit with code 2; `--debug`
shows the traceback.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from mscv_viz import flags
from mscv_viz.errors import InputError, MscvError
from mscv_viz.methods import NETWORK_METHODS

log = logging.getLogger("mscv_viz")
EXIT_USAGE = 2
# `mscv train` flags that are TrainConfig fields of the same name, typed and documented by the field
TRAIN_CONFIG_FLAGS = (
    "init_from",
    "steps",
    "batch_size",
    "lr",
    "model_preset",
    "loss_lambda",
    "loss_warmup_steps",
    "validate_every",
    "validation_root",
    "checkpoint_every",
    "teacher",
    "threads",
    "real_fraction",
    "proxy_weight",
    "proxy_teacher",
    "real_sampling",
    "photometric_weight",
    "smoothness_weight",
    "volume_loss_weight",
    "head_ce_weight",
)


def _method_args(p: argparse.ArgumentParser) -> None:
    flags.add_method_flag(p)
    p.add_argument(
        "--scale",
        type=float,
        default=1.0,
        help="mscvnet: run the network on the pair resized by this factor in (0, 1] and up-sample its "
        "disparity (0.5: about 4x faster, less accurate; see the README's Speed section); default 1",
    )
    flags.add_range_flag(p)
    flags.add_model_flags(p)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mscv",
        description="MSCVNet stereo matching and diagnostics.",
        epilog="weights (--weights): 'mscvnet-lite-thin' (the CPU default), 'mscvnet' (the full network, the GPU "
        "default) or 'untrained'; docs/weights.md",
    )
    parser.add_argument("--debug", action="store_true", help="show full tracebacks for errors")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    sub = parser.add_subparsers(dest="command", required=True)

    _predict_parser(sub)
    _stages_parser(sub)
    _eval_parser(sub)
    _bench_parser(sub)
    _export_parser(sub)
    _train_parser(sub)
    _adapt_parser(sub)
    _refinement_parser(sub)
    return parser


def _predict_parser(sub) -> None:
    """`mscv predict`."""
    p = sub.add_parser("predict", help="disparity of one rectified pair")
    flags.add_pair_flags(p, required=True)
    p.add_argument(
        "--output",
        required=True,
        type=Path,
        help="output by suffix: .pfm or .npy (float32 pixels), .png (KITTI uint16, d * 256)",
    )
    p.add_argument(
        "--color",
        type=Path,
        default=None,
        help="also write a colour-mapped disparity PNG here (turbo, with a colour bar under the image)",
    )
    p.add_argument(
        "--color-range",
        type=_color_range,
        default=None,
        metavar="LO,HI",
        help="disparity range of --color's colours, px, e.g. 0,96: the same colour means the same disparity in "
        "every image (default: 0 to this image's 99.5th percentile)",
    )
    p.add_argument(
        "--holes",
        action="store_true",
        help="leave pixels that fail MSCVNet's left-right check (occluded, out of view) empty: NaN in "
        ".pfm / .npy, 0 (invalid) in KITTI .png; default: filled from their consistent neighbours",
    )
    _method_args(p)


def _stages_parser(sub) -> None:
    """`mscv stages`."""
    p = sub.add_parser("stages", help="dump every MSCVNet stage tensor of one pair to an .npz")
    flags.add_pair_flags(p, required=True)
    flags.add_ground_truth_flags(p, use="adds discontinuity_mask and error")
    p.add_argument(
        "--output", required=True, type=Path, help="output .npz (float32 arrays named like the Stages fields)"
    )
    flags.add_model_flags(
        p,
        device=False,
        precision="fp32",
        precision_help="fp32 (default: the exact path, what an independent check expects) or bf16",
    )


def _eval_parser(sub) -> None:
    """`mscv eval`."""
    p = sub.add_parser("eval", help="score a method (or predictions on disk) on a dataset with devkit metrics")
    flags.add_dataset_flags(p, required=True)
    p.add_argument(
        "--pred-dir",
        type=Path,
        default=None,
        help="score predictions already on disk (KITTI PNG, PFM or NPY named like the left images)",
    )
    p.add_argument("--json", type=Path, default=None, help="write per-pair and summary metrics here")
    p.add_argument("--limit", type=int, default=None, help="only the first N pairs")
    p.add_argument(
        "--compare",
        metavar="A,B",
        default=None,
        help="score two methods on the same pairs instead of --method: each a method name, weights "
        "(untrained, mscvnet, mscvnet-lite-thin, a checkpoint path) or METHOD@WEIGHTS; pairs where B is worse first",
    )
    p.add_argument(
        "--why",
        action="store_true",
        help="--method mscvnet: also the cause of every wrong pixel (beyond range, out of view, occluded, "
        "post-processing, no volume had it, the cascade lost it, regression) as shares, printed and in --json "
        "(docs/why.md)",
    )
    _method_args(p)


def _bench_parser(sub) -> None:
    """`mscv bench`."""
    p = sub.add_parser("bench", help="time MSCVNet per stage against OpenCV SGBM on the bundled KITTI pair")
    p.add_argument(
        "--size",
        type=flags.size,
        action="append",
        default=None,
        help="HxW to resize the pair to (repeatable; default 375x1242, 256x832, 192x624)",
    )
    p.add_argument("--batch", type=int, default=1, help="also time a batch of N pairs (seconds per pair)")
    p.add_argument("--repeats", type=int, default=5, help="timed runs per figure (the median is reported)")
    flags.add_model_flags(p, precision=None)
    p.add_argument("--no-rerun", action="store_true", help="skip timing the Rerun logging of every stage")
    p.add_argument(
        "--profile",
        action="store_true",
        help="also print where the first size's time, FLOPs and bytes go, per stage and per layer (docs/speed.md)",
    )
    flags.add_method_flag(
        p,
        (*NETWORK_METHODS, "census-sgm"),
        "mscvnet-onnx also times the exported graph, census-sgm census + SGM (beside PyTorch MSCVNet and SGBM): ",
    )
    p.add_argument("--json", type=Path, default=None, help="write every figure here")


def _export_parser(sub) -> None:
    """`mscv export`."""
    p = sub.add_parser("export", help="export MSCVNet to ONNX (dynamic height and width)")
    p.add_argument("--onnx", required=True, type=Path, help="output .onnx file")
    flags.add_model_flags(p, device=False, precision=None)
    p.add_argument(
        "--check",
        type=Path,
        nargs=2,
        metavar=("LEFT", "RIGHT"),
        default=None,
        help="after exporting, compare ONNX Runtime with PyTorch on this pair and print max |delta d|",
    )


def _train_parser(sub) -> None:
    """`mscv train`."""
    from mscv_viz.train.recipe import RECIPES

    p = sub.add_parser("train", help="train MSCVNet (procedural data by default); works under torchrun")
    p.add_argument(
        "--recipe",
        choices=tuple(RECIPES),
        default="synthetic-cpu",
        help="synthetic-cpu (procedural data, runs here), sceneflow / kitti-finetune / kitti-final (the paper's)",
    )
    p.add_argument("--out", required=True, type=Path, help="run folder: last.pt, best.pt, train-*.rrd")
    p.add_argument("--resume", action="store_true", help="continue exactly from OUT/last.pt")
    p.add_argument(
        "--data",
        default=None,
        help="override the recipe's data: procedural, sceneflow, kitti, kitti2015, kitti2012",
    )
    p.add_argument(
        "--data-root",
        action="append",
        default=None,
        type=str,
        help="dataset root (repeat for kitti: first KITTI 2012, then KITTI 2015)",
    )
    p.add_argument("--crop", type=flags.size, default=None, help="training crop HxW, multiples of 16")
    p.add_argument(
        "--procedural",
        action="append",
        type=_key_value,
        metavar="FIELD=VALUE",
        help="procedural data: set a ProceduralStereoConfig field (repeatable), e.g. low_texture_prob=0.3 "
        "or object_radius=0.04,1.2 (a range)",
    )
    p.add_argument(
        "--out-of-view",
        choices=("ignore", "include"),
        default=None,
        help="pixels whose match lies beyond the right image's edge (x - d < 0): leave them out of the "
        "loss, or train on them (the network then learns to extrapolate there)",
    )
    p.add_argument(
        "--precision",
        choices=flags.PRECISIONS,
        default=None,
        help="bf16 autocast, fp32, or auto (default: bf16 on CUDA and on CPUs with AVX512-BF16 / AMX, else fp32)",
    )
    p.add_argument("--workers", type=int, default=None, help="data-loader worker processes")
    p.add_argument(
        "--frozen-norm",
        action="store_true",
        default=None,
        help="hold BatchNorm's running statistics fixed (its scale and shift still train): for fine-tuning "
        "a model whose statistics were calibrated, e.g. --init-from mscv_viz/weights/mscvnet.pt "
        "--model-preset mscvnet-fast-bn, at batch sizes too small to estimate them",
    )
    p.add_argument("--seed", type=int, default=None, help="random seed")
    p.add_argument(
        "--unlabeled",
        action="append",
        default=None,
        metavar="[LAYOUT:]ROOT",
        help="real pairs without ground truth to mix in (repeatable): a pairs.csv manifest or its folder, or "
        "LAYOUT:ROOT with LAYOUT kitti2015 / kitti2012 / sceneflow / middlebury2014 (their ground truth is not read)",
    )
    p.add_argument(
        "--reinit",
        action="append",
        default=None,
        metavar="PREFIX",
        help="parameters whose names start with PREFIX keep their fresh initialisation over --init-from "
        "(repeatable; e.g. features. to restart the U-Net, head.mix for the head's cost-mix weights)",
    )
    p.add_argument(
        "--no-reinit",
        action="store_true",
        help="keep every weight of --init-from (the recipe's --reinit prefixes are dropped): to continue a "
        "run whose U-Net already learned, e.g. --init-from checkpoints/fullself2/last.pt",
    )
    p.add_argument(
        "--lr-scale",
        action="append",
        default=None,
        type=_key_value,
        metavar="PREFIX=FACTOR",
        help="learning-rate multiplier for the parameters whose names start with PREFIX (repeatable; replaces "
        "the recipe's; e.g. features.=5)",
    )
    _config_flags(p, TRAIN_CONFIG_FLAGS)
    p.add_argument("--no-progress", action="store_true", help="a plain line every 10 log intervals instead of a bar")


def _adapt_parser(sub) -> None:
    """`mscv adapt`."""
    p = sub.add_parser(
        "adapt",
        help="adapt a checkpoint to your own pairs without ground truth (self-supervised), with a before/after report",
    )
    p.add_argument(
        "pairs",
        nargs="+",
        metavar="[LAYOUT:]ROOT",
        help="your rectified pairs: a pairs.csv manifest (left,right per row) or its folder, or LAYOUT:ROOT with "
        "LAYOUT kitti2015 / kitti2012 / sceneflow / middlebury2014 (ground truth, where present, is only scored)",
    )
    p.add_argument("--out", required=True, type=Path, help="run folder: last.pt (the adapted weights), report.md")
    flags.add_model_flags(
        p,
        device=False,
        precision=None,
        weights_help="checkpoint to adapt; default: the full network ('mscvnet', the one its recipe was measured on)",
    )
    p.add_argument("--resume", action="store_true", help="continue an interrupted adaptation from OUT/last.pt")
    p.add_argument("--steps", type=int, default=None, help="optimizer steps (default 300)")
    p.add_argument(
        "--batch-size", type=int, default=None, help="crops per step (default 2; 40 % of them procedural scenes)"
    )
    p.add_argument("--crop", type=flags.size, default=None, help="crop HxW, multiples of 16 (default 128x640)")
    p.add_argument("--lr", type=float, default=None, help="peak learning rate (default 5e-5)")
    p.add_argument("--report-limit", type=int, default=None, help="score only the first N pairs before/after")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


# `mscv train-refinement` flags: RefinementConfig fields of the same name
REFINEMENT_CONFIG_FLAGS = (
    "weights", "grid", "channels", "steps", "batch_size", "lr", "procedural_scenes", "procedural_fraction",
    "photometric_weight", "smoothness_weight", "photometric_edge_px", "max_pair_pixels", "init_from", "seed",
    "checkpoint_every", "threads",
)  # fmt: skip


def _refinement_parser(sub) -> None:
    from mscv_viz.train.refine import RefinementConfig

    p = sub.add_parser(
        "train-refinement",
        help="train the sub-pixel refinement stage over a trained network's frozen weights "
        "(procedural truth and real pairs' photometric error; docs/training.md)",
    )
    p.add_argument("--out", required=True, type=Path, help="run folder: last.pt (the network with its refinement)")
    p.add_argument(
        "--unlabeled", action="append", metavar="[LAYOUT:]ROOT",
        help="real rectified pairs without ground truth (a pairs.csv manifest, or LAYOUT:ROOT); repeatable",
    )  # fmt: skip
    p.add_argument("--crop", type=flags.size, default=None, help="training crop HxW, even (default 192x384)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run from OUT/last.pt")
    p.add_argument("--no-progress", action="store_true", help="a plain line every 100 steps instead of a bar")
    _config_flags(p, REFINEMENT_CONFIG_FLAGS, RefinementConfig, "default: %(default)s")
    p.set_defaults(**{k: getattr(RefinementConfig(), k) for k in REFINEMENT_CONFIG_FLAGS})


def _config_flags(
    p: argparse.ArgumentParser, names: tuple[str, ...], config_cls=None, default_text: str = "default: the recipe's"
) -> None:
    """One --flag per field of `config_cls` (TrainConfig unless given), typed and documented from
    the field itself (its metadata's "help"; default: the recipe's)."""
    import dataclasses

    from mscv_viz.train.recipe import TrainConfig

    kinds = {f.name: f for f in dataclasses.fields(config_cls or TrainConfig)}
    for name in names:
        f = kinds[name]
        doc = f.metadata.get("help", "").replace("%", "%%")
        p.add_argument(
            f"--{name.replace('_', '-')}", type=type(f.default), default=None,
            help=f"{doc} ({default_text})",
        )  # fmt: skip


def _color_range(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected LO,HI in pixels such as 0,96") from None
    if not hi > lo:
        raise argparse.ArgumentTypeError(f"{text!r}: HI must be larger than LO")
    return lo, hi


@contextmanager
def _naming(path: Path):
    """An InputError raised inside (a pair too small or too large) names the file it came from."""
    try:
        yield
    except InputError as e:
        raise InputError(f"{path}: {e}") from e


def _write_color(path: Path, disparity: np.ndarray, value_range: tuple[float, float] | None = None) -> None:
    from mscv_viz.diagnostics.colors import color_bar, colorize_disparity, with_color_bar
    from mscv_viz.io.images import write_png

    if value_range is None:
        finite = disparity[np.isfinite(disparity)]
        value_range = (0.0, float(np.percentile(finite, 99.5)) if finite.size else 192.0)
    image = colorize_disparity(disparity, *value_range)
    write_png(path, with_color_bar(image, color_bar(image.shape[1], *value_range, "turbo", "disparity (px)")))


def cmd_predict(args) -> int:
    from mscv_viz.datasets.calibration import ndisp_beside
    from mscv_viz.datasets.sample import pair_name, stated_range
    from mscv_viz.io.atomic import check_writable
    from mscv_viz.io.disparity import check_disparity_output, write_disparity
    from mscv_viz.io.images import read_pair
    from mscv_viz.methods import get_method

    check_disparity_output(args.output)  # a bad --output or --color is refused before the network runs
    if args.color:
        if args.color.suffix.lower() != ".png":
            raise InputError(f"{args.color}: --color writes a PNG; give a .png file name")
        check_writable(args.color)
    left, right = read_pair(args.left, args.right)
    name = pair_name(args.left)
    max_disparity = args.max_disparity
    if max_disparity is None and (max_disparity := stated_range(ndisp_beside(args.left), left.shape[1])):
        log.info("%s: disparity range %g px (ndisp of %s)", name, max_disparity, args.left.parent / "calib.txt")
    method = get_method(args.method, args.weights, args.device, args.precision, fill=not args.holes, scale=args.scale)
    with _naming(args.left):  # the network checks the pair's size and memory first
        disparity = method(left, right, max_disparity=max_disparity, name=name)
    write_disparity(args.output, disparity)
    log.info("wrote %s (%s, %dx%d, %s)", args.output, name, disparity.shape[1], disparity.shape[0], args.method)
    if args.color:
        _write_color(args.color, disparity, args.color_range)
        log.info("wrote %s", args.color)
    return 0


def cmd_stages(args) -> int:
    import torch

    from mscv_viz.inference import load_model, run_model
    from mscv_viz.io.atomic import atomic_path
    from mscv_viz.io.disparity import read_disparity
    from mscv_viz.io.images import read_pair
    from mscv_viz.ops.discontinuity import discontinuity_mask

    left, right = read_pair(args.left, args.right)
    model = load_model(args.weights)
    with _naming(args.left):
        out = run_model(model, left, right, return_stages=True, precision=args.precision)
    arrays = {name: t[0].float().cpu().numpy() for name, t in out.stages.items()}
    if args.gt is not None:
        gt = read_disparity(args.gt, scale=args.gt_scale)
        if not np.isfinite(gt).any():
            raise InputError(f"{args.gt}: no finite ground-truth disparity (all NaN/inf)")
        if gt.shape != left.shape[:2]:
            raise InputError(
                f"{args.gt}: ground truth is {gt.shape[1]}x{gt.shape[0]}, images are {left.shape[1]}x{left.shape[0]}"
            )
        arrays["discontinuity_mask"] = discontinuity_mask(torch.from_numpy(gt)).numpy().astype(np.float32)
        arrays["error"] = (arrays["disparity"][0] - gt).astype(np.float32)
    with atomic_path(args.output) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
    log.info("wrote %s: %s", args.output, ", ".join(f"{k} {v.shape}" for k, v in arrays.items()))
    return 0


def _prediction_reader(pred_dir: Path):
    from mscv_viz.io.disparity import read_disparity

    if not pred_dir.is_dir():
        raise InputError(f"{pred_dir}: prediction folder not found")

    def read(sample) -> np.ndarray:
        stems = [sample.name, sample.name.split("/")[-1]]  # nested names (Scene Flow) first
        if sample.left_path is not None:
            stems.append(Path(sample.left_path).stem)
        for stem in stems:
            for suffix in (".png", ".pfm", ".npy"):
                path = pred_dir / f"{stem}{suffix}"
                if path.is_file():
                    pred = read_disparity(path)
                    if pred.shape != sample.left.shape[:2]:
                        raise InputError(
                            f"{path}: prediction is {pred.shape[1]}x{pred.shape[0]}, "
                            f"the pair is {sample.left.shape[1]}x{sample.left.shape[0]}"
                        )
                    return pred
        raise InputError(f"{pred_dir}: no prediction for {sample.name} (looked for {stems[1]}.png/.pfm/.npy)")

    return read


def cmd_eval(args) -> int:
    from mscv_viz.datasets import open_dataset
    from mscv_viz.evaluation import evaluate_dataset
    from mscv_viz.io.atomic import atomic_write

    dataset = open_dataset(args.dataset, args.root, args.split)
    if args.limit is not None:
        dataset = _Limited(dataset, args.limit)
    if args.why and (args.method != "mscvnet" or args.pred_dir is not None or args.compare is not None):
        raise InputError("--why walks the network's stages: it takes --method mscvnet, not --pred-dir or --compare")
    if args.why and (args.scale != 1 or args.max_disparity is not None):
        raise InputError("--why explains the full-resolution network: leave out --scale and --max-disparity")
    if args.max_disparity is not None and (args.pred_dir is not None or args.compare is not None):
        raise InputError("--max-disparity goes with the method eval runs, not --pred-dir or --compare")
    if args.compare is not None:
        return _eval_compare(args, dataset)
    tally = None
    if args.pred_dir is not None:
        rows, summary = evaluate_dataset(args.dataset, dataset, predictions=_prediction_reader(args.pred_dir))
        method = f"predictions in {args.pred_dir}"
    elif args.why:  # one forward pass a pair: its stages explain what it scores
        from mscv_viz.attribution import WhyTally, explaining_predictor
        from mscv_viz.inference import load_model

        tally = WhyTally(args.dataset)
        model = load_model(args.weights, args.device)
        predict = explaining_predictor(model, args.dataset, tally, args.precision)
        rows, summary = evaluate_dataset(args.dataset, dataset, predictions=predict)
        method = args.method
    else:
        from mscv_viz.datasets.sample import sample_range
        from mscv_viz.methods import get_method

        rows, summary = evaluate_dataset(
            args.dataset,
            dataset,
            method=get_method(args.method, args.weights, args.device, args.precision, scale=args.scale),
            pair_range=lambda sample: args.max_disparity or sample_range(sample),
        )
        method = args.method
    _print_table(rows, summary, f"{args.dataset} ({method})")
    for s in summary.get("skipped", ()):
        print(f"left out (not scored): {s['name']}: {s['error']}")
    why = None
    if tally is not None:
        from mscv_viz.attribution import why_table

        why = tally.report()
        print(why_table(why))
    if args.json:
        with atomic_write(args.json, "w") as f:
            json.dump(
                {
                    "dataset": args.dataset,
                    "root": str(args.root),
                    "method": method,
                    "pairs": rows,
                    "summary": summary,
                    **({"why": why} if why is not None else {}),
                },
                f,
                indent=2,
                default=float,
            )
    return 0


def _eval_compare(args, dataset) -> int:
    from mscv_viz.comparison import compare_dataset, method_from_spec, parse_compare
    from mscv_viz.io.atomic import atomic_write

    if args.pred_dir is not None or args.scale != 1:
        raise InputError("--compare runs both methods itself: drop --pred-dir and --scale")
    a, b = parse_compare(args.compare)
    fns = [method_from_spec(s, args.device, args.precision) for s in (a, b)]
    rows, summary = compare_dataset(args.dataset, dataset, *fns)
    key = summary["metric"]
    print(f"# {args.dataset}: A = {a.label}, B = {b.label}; {key} per pair, pairs where B is worse first")
    print(f"# right / wrong per pixel: {summary['rule']}; shares in % of ground-truth pixels")
    shares = ("only A right", "only B right", "both right", "neither right")
    print("pair".ljust(36) + "".join(c.rjust(11) for c in ("A", "B", "B - A")) + "".join(s.rjust(15) for s in shares))
    for r in rows:
        cells = [_fmt(r["a"]), _fmt(r["b"]), _fmt(r["difference"])]
        print(str(r["name"])[:35].ljust(36) + "".join(c.rjust(11) for c in cells)
              + "".join(_fmt(r.get(s)).rjust(15) for s in shares))  # fmt: skip
    total = [_fmt(summary["a"].get(key)), _fmt(summary["b"].get(key)), _fmt(summary["difference"])]
    print("summary".ljust(36) + "".join(c.rjust(11) for c in total))
    if args.json:
        with atomic_write(args.json, "w") as f:
            json.dump({"dataset": args.dataset, "root": str(args.root), "a": a.label, "b": b.label,
                       "pairs": rows, "summary": summary}, f, indent=2, default=float)  # fmt: skip
    return 0


class _Limited:
    def __init__(self, dataset, n: int):
        self.dataset, self.n = dataset, min(n, len(dataset))

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int):
        if i >= self.n:
            raise IndexError(i)
        return self.dataset[i]


_SHOWN = (
    "d1_all",
    "d1_all_noc",
    "d1_bg",
    "d1_fg",
    "out_noc_3",
    "out_all_3",
    "avg_all",
    "epe",
    "bad_1",
    "bad_2",
    "bad_3",
    "bad_4",
    "avgerr",
    "rms",
    "density",
    "seconds",
)


def _print_table(rows: list[dict], summary: dict, title: str) -> None:
    keys = [k for k in _SHOWN if any(k in r and r[k] is not None for r in rows)]
    print(f"# {title}")
    print("pair".ljust(40) + "".join(k.rjust(12) for k in keys))
    for r in rows:
        print(str(r["name"])[:39].ljust(40) + "".join(_fmt(r.get(k)).rjust(12) for k in keys))
    s = dict(summary, seconds=summary.get("seconds_per_pair"))
    print("summary".ljust(40) + "".join(_fmt(s.get(k)).rjust(12) for k in keys))


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.3f}" if isinstance(v, float) else str(v)


def _key_value(text: str) -> tuple[str, float | tuple[float, ...]]:
    """FIELD=VALUE with a numeric value, or FIELD=LOW,HIGH for a range (the procedural generator's
    knobs are numbers and ranges of numbers)."""
    key, sep, value = text.partition("=")
    try:
        if not sep or not key:
            raise ValueError
        numbers = tuple(float(v) for v in value.split(","))
        return key, numbers[0] if len(numbers) == 1 else numbers
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected FIELD=NUMBER or FIELD=LOW,HIGH, got {text!r}") from None


def _cap_onednn_for_training() -> None:
    """hardware.cap_onednn_for_training, said in a log line where it acts."""
    from mscv_viz.hardware import cap_onednn_for_training

    if isa := cap_onednn_for_training():
        log.info("oneDNN held at %s for training on this AMD AVX-512 CPU (its AVX-512 kernels crash here; "
                 "docs/training.md); fp32 unless --precision bf16", isa)  # fmt: skip


def cmd_train(args) -> int:
    from mscv_viz.train.recipe import RECIPES, recipe
    from mscv_viz.train.trainer import train

    _cap_onednn_for_training()

    cfg = recipe(
        args.recipe,
        data=args.data,
        data_roots=tuple(args.data_root) if args.data_root else None,
        crop=args.crop,
        procedural={**RECIPES[args.recipe].procedural, **dict(args.procedural)} if args.procedural else None,
        ignore_out_of_view=None if args.out_of_view is None else args.out_of_view == "ignore",
        precision=args.precision,
        num_workers=args.workers,
        frozen_norm=args.frozen_norm,
        seed=args.seed,
        unlabeled=tuple(args.unlabeled) if args.unlabeled else None,
        reinit=() if args.no_reinit else tuple(args.reinit) if args.reinit else None,
        lr_scales=dict(args.lr_scale) if args.lr_scale else None,
        **{name: getattr(args, name) for name in TRAIN_CONFIG_FLAGS},
    )
    path = train(cfg, args.out, resume=args.resume, progress=not args.no_progress, steps=args.steps)
    log.info("checkpoint: %s", path)
    return 0


def cmd_adapt(args) -> int:
    _cap_onednn_for_training()
    from mscv_viz.inference import FULL, weights_path
    from mscv_viz.train.adapt import adapt

    weights = weights_path(FULL if args.weights is None else args.weights)
    if weights == "untrained":
        raise InputError("adapt needs a trained checkpoint to start from (--weights PATH)")
    path = adapt(
        weights, tuple(args.pairs), args.out, resume=args.resume, progress=not args.no_progress,
        report_limit=args.report_limit, steps=args.steps, batch_size=args.batch_size, crop=args.crop, lr=args.lr,
    )  # fmt: skip
    log.info("adapted weights: %s (view them: python app.py --weights %s)", path, path)
    return 0


def cmd_train_refinement(args) -> int:
    from mscv_viz.train.refine import RefinementConfig, train_refinement

    cfg = RefinementConfig(
        unlabeled=tuple(args.unlabeled or ()),
        **({"crop": args.crop} if args.crop else {}),
        **{name: getattr(args, name) for name in REFINEMENT_CONFIG_FLAGS},
    )
    path = train_refinement(cfg, args.out, resume=args.resume, progress=not args.no_progress)
    log.info("network with its refinement: %s (view it: python app.py --weights %s)", path, path)
    return 0


def cmd_bench(args) -> int:
    from mscv_viz.bench import bench
    from mscv_viz.io.atomic import atomic_write

    sizes = args.size or [(375, 1242), (256, 832), (192, 624)]
    results = bench(
        sizes,
        batch=args.batch,
        repeats=args.repeats,
        weights=args.weights,
        device=args.device,
        log_rerun=not args.no_rerun,
        onnx=args.method == "mscvnet-onnx",
        census_sgm=args.method == "census-sgm",
        profile=args.profile,
    )
    if args.json:
        with atomic_write(args.json, "w") as f:
            json.dump(results, f, indent=2)
    return 0


def cmd_export(args) -> int:
    from mscv_viz.export import OnnxPredictor, export_onnx, parity
    from mscv_viz.inference import load_model

    model = load_model(args.weights)
    export_onnx(model, args.onnx)
    log.info("wrote %s", args.onnx)
    if args.check:
        from mscv_viz.io.images import read_pair

        left, right = read_pair(*args.check)
        p = parity(OnnxPredictor(args.onnx), model, left, right)
        print(
            f"ONNX Runtime vs PyTorch fp32 on {args.check[0].name}: max |delta d| {p['max_delta_px']:.5f} px, "
            f"mean {p['mean_delta_px']:.5f} px; left-right verdicts agree on "
            f"{100 * p['consistency_agreement']:.3f} % of pixels; final disparity within 0.05 px on "
            f"{100 * p['final_within_0.05px']:.3f} %"
        )
    return 0


COMMANDS = {
    "bench": cmd_bench,
    "export": cmd_export,
    "predict": cmd_predict,
    "stages": cmd_stages,
    "eval": cmd_eval,
    "train": cmd_train,
    "adapt": cmd_adapt,
    "train-refinement": cmd_train_refinement,
}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO, format="mscv: %(message)s")
    from mscv_viz.hardware import keep_freed_memory

    keep_freed_memory()  # this process only runs the network: keep its volumes' memory mapped
    try:
        return COMMANDS[args.command](args)
    except MscvError as e:
        if args.debug:
            raise
        print(f"mscv: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("mscv: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
