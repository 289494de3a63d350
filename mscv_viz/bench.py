"""`mscv bench`: MSCVNet per stage against OpenCV SGBM on the same pair, in one run.

Every figure is a median over repeats after warm-up; ratios are against SGBM measured in the
same run on the same image, the default network's also between the fastest calls of each (a
busy host slows the two-thread network and one-thread SGBM unevenly, either more than the other:
docs/speed.md). Stage times come from the profiler labels in `MSCVNet.forward`.
"""

from __future__ import annotations

import contextlib
import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import torch

from mscv_viz.accel import accelerate, native_enabled
from mscv_viz.baselines.sgbm import sgbm_disparity
from mscv_viz.datasets import SAMPLE_ROOT
from mscv_viz.hardware import bf16_supported, fast_path_summary, keep_freed_memory
from mscv_viz.inference import (
    FULL,
    FULL_WEIGHTS,
    LITE_THIN,
    NAMED_WEIGHTS,
    default_weights,
    load_model,
    predict,
    run_model,
)
from mscv_viz.model.mscvnet import MSCVNet
from mscv_viz.model.stages import STAGE_NAMES

HALF_SCALE = 0.5  # the input scale bench also times (`mscv predict --scale`)


def load_bench_pair(size: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The bundled KITTI pair, resized (area / linear) to size = (H, W) when given."""
    from mscv_viz.io.images import read_pair

    left, right = read_pair(SAMPLE_ROOT / "image_2" / "000000_10.png", SAMPLE_ROOT / "image_3" / "000000_10.png")
    if size is not None and size != left.shape[:2]:
        left, right = (cv2.resize(im, (size[1], size[0]), interpolation=cv2.INTER_AREA) for im in (left, right))
    return left, right


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _interleaved_times(fns: dict, repeats: int) -> dict[str, list[float]]:
    """Seconds of each function per round, timed in turns: each round calls every function twice
    in a row and times the second call (the first re-warms caches and the allocator after the
    others, as a user running one method over and over would have them)."""
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            fn()
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    return times


@contextlib.contextmanager
def _native_stderr_silenced():
    """File descriptor 2 to /dev/null: the profiler's C++ side prints "profiler_start/stop" lines
    there that no flag turns off. A no-op where stderr has no descriptor (captured output)."""
    try:
        fd = sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):  # io.UnsupportedOperation is an OSError
        yield
        return
    sys.stderr.flush()
    saved, devnull = os.dup(fd), os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, fd)
    try:
        yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)


def stage_times(model: MSCVNet, left: np.ndarray, right: np.ndarray, precision: str) -> dict[str, float]:
    """Seconds per labelled stage of one forward pass (profiler wall time of each label). An
    operator named like a stage (mscv::correlation inside the correlation stage) is not a stage."""
    from torch.profiler import ProfilerActivity, profile

    with _native_stderr_silenced(), profile(activities=[ProfilerActivity.CPU]) as prof:
        run_model(model, left, right, precision=precision)
    return stage_seconds(prof.events())


def stage_seconds(events) -> dict[str, float]:
    """Seconds per stage label (STAGE_NAMES) over profiler events, each label's outermost events only."""
    out: dict[str, float] = {}
    for evt in events:
        name = evt.name.removeprefix("mscv::")
        if evt.name.startswith("mscv::") and name in STAGE_NAMES and not _inside(evt, evt.name):
            out[name] = out.get(name, 0.0) + evt.cpu_time_total / 1e6
    return out


def _inside(evt, name: str) -> bool:
    """Whether a profiler event runs inside one named `name`."""
    parent = evt.cpu_parent
    while parent is not None:
        if parent.name == name:
            return True
        parent = parent.cpu_parent
    return False


def peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def bench(
    sizes: list[tuple[int, int]],
    batch: int = 1,
    repeats: int = 5,
    weights=None,
    device: str = "cpu",
    disparities: tuple[int, ...] = (96, 192),
    log_rerun: bool = True,
    onnx: bool = False,
    census_sgm: bool = False,
    profile: bool = False,
    progress=print,
) -> dict:
    """Run every measurement; returns a JSON-able dict and prints a table as it goes.

    onnx: also time the exported graph in ONNX Runtime (`--method mscvnet-onnx`). census_sgm: also
    time `--method census-sgm` (once per size, outside the interleaved repeats: it takes seconds).
    profile: also where the first size's time, FLOPs and bytes go, per stage and per layer
    (`mscv_viz.profile`, fp32)."""
    models = _bench_models(weights, device, onnx)
    model = models["default"]
    precisions = ["fp32"]
    if device == "cuda" or bf16_supported():
        precisions.append("bf16")
    path = fast_path_summary(device, native_kernels=native_enabled())
    path["matmul_gflops_fp32"] = matmul_gflops(device)
    results: dict = {
        "weights": model.provenance.get("weights"),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        **path,
        "malloc_keeps_freed_memory": keep_freed_memory(),
        "sizes": [],
    }
    progress(_machine_line(device, path, results["weights"]))
    for size in sizes:
        row = _size_row(models, size, precisions, repeats, batch, census_sgm)
        results["sizes"].append(row)
        progress(_format_row(row, precisions))
    if profile:
        results["profile"] = _profile(model, sizes[0], repeats, path["matmul_gflops_fp32"], progress)
    results["disparities"] = _disparity_growth(model, sizes[0], disparities, precisions[-1], repeats, progress)
    if log_rerun:
        results["rerun"] = _bench_logging(model, sizes[0])
        r = results["rerun"]
        progress(
            f"  viewer: logging every stage to Rerun {r['log_s']:.2f} s for the first pair "
            f"({r['rrd_mb']:.1f} MB .rrd), {r['log_next_s']:.2f} s for each next; "
            f"inference with stages {r['inference_s']:.2f} s, "
            f"diagnostics {r['diagnostics_s']:.2f} s"
        )
    return results


def _bench_models(weights, device: str, onnx: bool) -> dict:
    """The models a bench times: "default" (`weights`), and with the default weights the other
    of the two shipped networks (the full one where the default is the lighter one, a CPU, else
    the lighter one: "full" or "lite"); "onnx", the exported graph's predictor, when asked for.
    Absent ones are None."""
    models = {"default": load_model(weights, device), "other": None, "onnx": None}
    other_name = (FULL if default_weights(device) != FULL_WEIGHTS else LITE_THIN) if weights is None else None
    if other_name and NAMED_WEIGHTS[other_name].is_file():
        models["other"] = load_model(other_name, device)
    models["other_key"] = "full" if other_name == FULL else "lite"
    if onnx:
        from mscv_viz.export import OnnxPredictor, onnx_for_weights

        models["onnx"] = OnnxPredictor(onnx_for_weights(weights))
    return models


def _machine_line(device: str, path: dict, weights) -> str:
    features = ", ".join(k[4:] for k, v in path.items() if k.startswith("has_") and v) or "none of AVX2 / AVX-512"
    if path["avx512_held_at_avx2"]:
        features += f" (AVX-512 present, held at {path['cpu_capability']} by ATEN_CPU_CAPABILITY)"
    return (
        f"{device}: {torch.get_num_threads()} threads, vector features {features}; path: "
        f"{path['default_precision']}, native kernels {'on' if path['native_kernels'] else 'off'}, "
        f"oneDNN conv+ReLU fusion {'on' if path['onednn_conv_relu_fusion'] else 'off'}; "
        f"fp32 matrix product peak measured {path['matmul_gflops_fp32']:.0f} GFLOP/s; "
        f"MSCVNet below is {weights}"
    )


def _size_row(models: dict, size, precisions: list[str], repeats: int, batch: int, census_sgm: bool) -> dict:
    """Every figure of one size: the interleaved timings, their ratios to SGBM, the precisions'
    differences, stage times, GFLOP and memory."""
    model, other, onnx_predictor = models["default"], models["other"], models["onnx"]
    other_key = models["other_key"]
    left, right = load_bench_pair(size)
    row: dict = {"size": f"{size[0]}x{size[1]}"}
    best = precisions[-1]
    # Every method timed in turns, repeat by repeat, so that the machine's drift (10-20 % over
    # minutes here) moves all of them alike and the ratios stay honest. MSCVNet is timed as
    # a user waits for it: predict() (the network, the left-right check and the fill).
    timed = {mode: (lambda m=mode, a=left, b=right: sgbm_disparity(a, b, m)) for mode in ("sgbm", "sgbm3way")}
    for precision in precisions:
        timed[f"mscvnet_{precision}"] = lambda p=precision, a=left, b=right: predict(a, b, model=model, precision=p)
    # The speed knob: the network on the pair resized by HALF_SCALE (predict(scale=...)).
    timed["mscvnet_half_scale"] = lambda a=left, b=right, p=best: predict(
        a, b, model=model, precision=p, scale=HALF_SCALE
    )
    if other is not None:
        timed[f"mscvnet_{other_key}"] = lambda a=left, b=right, p=best: predict(a, b, model=other, precision=p)
    if onnx_predictor is not None:
        timed["mscvnet_onnx"] = lambda a=left, b=right: onnx_predictor(a, b)
    times = _interleaved_times(timed, repeats)
    row.update({f"{name}_s": statistics.median(ts) for name, ts in times.items()})
    # A busy host only adds time, unevenly between methods: the fastest calls' ratio is the
    # one nearest a quiet machine's.
    row.update({f"{name}_fastest_s": min(ts) for name, ts in times.items()})
    ref = run_model(model, left, right, precision="fp32").disparity
    for precision in precisions:
        row[f"mscvnet_{precision}_stages_s"] = stage_times(model, left, right, precision)
        d = run_model(model, left, right, precision=precision).disparity
        row[f"mscvnet_{precision}_mean_abs_diff_px"] = float((d.float() - ref.float()).abs().mean())
        row[f"ratio_{precision}_vs_sgbm"] = row[f"mscvnet_{precision}_s"] / row["sgbm_s"]
        row[f"fastest_ratio_{precision}_vs_sgbm"] = row[f"mscvnet_{precision}_fastest_s"] / row["sgbm_fastest_s"]
    row["ratio_half_scale_vs_sgbm"] = row["mscvnet_half_scale_s"] / row["sgbm_s"]
    if other is not None:
        row[f"ratio_{other_key}_vs_sgbm"] = row[f"mscvnet_{other_key}_s"] / row["sgbm_s"]
        row[f"mscvnet_{other_key}_stages_s"] = stage_times(other, left, right, best)
        row[f"{other_key}_gflop"] = prediction_gflop(other, left, right)
    if onnx_predictor is not None:
        row["ratio_onnx_vs_sgbm"] = row["mscvnet_onnx_s"] / row["sgbm_s"]
        d = onnx_predictor.raw(left, right)[0]  # the network's disparity, as `ref` (before any fill)
        row["mscvnet_onnx_mean_abs_diff_px"] = float(np.abs(d - ref[0, 0].float().cpu().numpy()).mean())
    if census_sgm:
        from mscv_viz.baselines.census_sgm import census_sgm_disparity

        t0 = time.perf_counter()
        census_sgm_disparity(left, right)
        row["census_sgm_s"] = time.perf_counter() - t0
        row["ratio_census_sgm_vs_sgbm"] = row["census_sgm_s"] / row["sgbm_s"]
    if batch > 1:
        row[f"batch{batch}_s_per_pair"] = _batch_seconds_per_pair(model, left, right, batch, best, repeats)
    row["gflop"] = prediction_gflop(model, left, right)
    row["achieved_gflops_fp32"] = row["gflop"] / row["mscvnet_fp32_s"]
    row["peak_rss_mb"] = peak_rss_mb()
    return row


def _batch_seconds_per_pair(model: MSCVNet, left, right, batch: int, precision: str, repeats: int) -> float:
    lt = torch.from_numpy(left).permute(2, 0, 1)[None].float().div(255).repeat(batch, 1, 1, 1)
    rt = torch.from_numpy(right).permute(2, 0, 1)[None].float().div(255).repeat(batch, 1, 1, 1)
    with torch.inference_mode(), torch.autocast("cpu", torch.bfloat16, enabled=precision == "bf16"):
        model(lt, rt)
        return _median_time(lambda a=lt, b=rt: model(a, b), max(2, repeats // 2)) / batch


def _profile(model: MSCVNet, size, repeats: int, peak_gflops: float, progress) -> dict:
    """Where the time goes at `size` in fp32 (mscv_viz.profile), by stage and by layer."""
    from mscv_viz.profile import profile_json, profile_parts, profile_table

    left, right = load_bench_pair(size)
    out = {}
    for depth, what in ((1, "stages"), (2, "layers")):
        rows = profile_parts(model, left, right, "fp32", depth=depth, repeats=max(1, repeats // 2))
        out[what] = profile_json(rows)
        progress(f"\nwhere the time goes at {size[0]}x{size[1]}, fp32, by {what}:\n")
        progress(profile_table(rows, peak_gflops if depth == 1 else None))
    return out


def _disparity_growth(model: MSCVNet, size, disparities, precision: str, repeats: int, progress) -> list[dict]:
    """Growth with the number of disparities at `size`, on a fresh (untrained) model prepared for
    inference as load_model prepares the shipped one, timed as predict()."""
    import logging

    left, right = load_bench_pair(size)
    rows = []
    inference_log = logging.getLogger("mscv_viz.inference")
    level = inference_log.level
    inference_log.setLevel(logging.ERROR)  # a range narrowed on purpose: no "piled up at the range end" warning
    try:
        for nd in disparities:
            m = accelerate(MSCVNet(replace(model.config, max_disp=nd)))
            predict(left, right, model=m, precision=precision)
            t = _median_time(lambda m=m, p=precision: predict(left, right, model=m, precision=p), max(2, repeats // 2))
            rows.append({"max_disp": nd, "mscvnet_s": t})
            progress(f"  max_disp {nd:4d}: MSCVNet {t * 1e3:7.1f} ms")
    finally:
        inference_log.setLevel(level)
    return rows


def _format_row(row: dict, precisions: list[str]) -> str:
    lines = [f"{row['size']}: SGBM {row['sgbm_s'] * 1e3:.0f} ms, SGBM_3WAY {row['sgbm3way_s'] * 1e3:.0f} ms"]
    for name in precisions:
        st = row[f"mscvnet_{name}_stages_s"]
        stages = ", ".join(f"{k} {st[k] * 1e3:.0f}" for k in STAGE_NAMES if k in st)
        lines.append(
            f"  MSCVNet {name}: {row[f'mscvnet_{name}_s'] * 1e3:.0f} ms  (MSCVNet / SGBM = "
            f"{row[f'ratio_{name}_vs_sgbm']:.2f}, fastest calls {row[f'fastest_ratio_{name}_vs_sgbm']:.2f}; "
            f"|d - d_fp32| {row[f'mscvnet_{name}_mean_abs_diff_px']:.3f} px)"
            f"\n    stages ms: {stages}"
        )
    lines.append(
        f"  MSCVNet {precisions[-1]} at input scale {HALF_SCALE}: {row['mscvnet_half_scale_s'] * 1e3:.0f} ms  "
        f"(MSCVNet / SGBM = {row['ratio_half_scale_vs_sgbm']:.2f}; less accurate, see the README)"
    )
    for key, what in (
        ("full", f"the full network (--weights {FULL}"),
        ("lite", f"the CPU's light network (--weights {LITE_THIN}"),
    ):
        if f"mscvnet_{key}_s" in row:
            st = row[f"mscvnet_{key}_stages_s"]
            lines.append(
                f"  MSCVNet {precisions[-1]}, {what}, {row[f'{key}_gflop']:.1f} GFLOP): "
                f"{row[f'mscvnet_{key}_s'] * 1e3:.0f} ms  (MSCVNet / SGBM = {row[f'ratio_{key}_vs_sgbm']:.2f})"
                f"\n    stages ms: {', '.join(f'{k} {st[k] * 1e3:.0f}' for k in STAGE_NAMES if k in st)}"
            )
    if "mscvnet_onnx_s" in row:
        lines.append(
            f"  MSCVNet ONNX Runtime: {row['mscvnet_onnx_s'] * 1e3:.0f} ms  (MSCVNet / SGBM = "
            f"{row['ratio_onnx_vs_sgbm']:.2f}; |d - d_fp32| {row['mscvnet_onnx_mean_abs_diff_px']:.4f} px)"
        )
    if "census_sgm_s" in row:
        lines.append(
            f"  census + 8-path SGM (--method census-sgm, one run): {row['census_sgm_s'] * 1e3:.0f} ms  "
            f"(/ SGBM = {row['ratio_census_sgm_vs_sgbm']:.1f})"
        )
    lines.append(
        f"  one prediction {row['gflop']:.1f} GFLOP (convolutions and matrix products, counted as direct "
        f"convolutions: the Winograd ones do fewer); fp32 ran at {row['achieved_gflops_fp32']:.0f} GFLOP/s "
        "of that count"
    )
    lines.append(f"  peak RSS {row['peak_rss_mb']:.0f} MB")
    return "\n".join(lines)


def prediction_gflop(model: MSCVNet, left, right) -> float:
    """GFLOP of one forward pass: every convolution and matrix product of the plain network
    (`profile.part_flops`, whose total it is: an upper bound on the arithmetic the network needs)."""
    from mscv_viz.profile import part_flops

    return part_flops(model, left, right, depth=0)[""]


def matmul_gflops(device: str = "cpu", n: int = 2048, repeats: int = 5) -> float:
    """fp32 GFLOP/s of an n x n matrix product on `device`: the peak this machine reaches."""
    a = torch.randn(n, n, device=device)
    b = torch.randn(n, n, device=device)
    torch.mm(a, b)

    def product():
        torch.mm(a, b)
        if device == "cuda":
            torch.cuda.synchronize()

    return 2 * n**3 / _median_time(product, repeats) / 1e9


def _bench_logging(model: MSCVNet, size: tuple[int, int]) -> dict:
    """Time to compute the diagnostics and log every stage of the KITTI pair to an .rrd, and its size.

    log_s: the first pair into a new recording (with the recording's setup and first-use imports);
    log_next_s: one more pair into the same recording, what each further pair of a sequence costs."""
    import tempfile

    from mscv_viz.datasets import open_dataset
    from mscv_viz.pipeline import Pipeline, ViewerOptions
    from mscv_viz.sinks.rerun_sink import RerunSink

    sample = open_dataset("kitti2015", SAMPLE_ROOT)[0]
    pipeline = Pipeline(ViewerOptions())
    pipeline.model = model
    pipeline.run(sample, "kitti2015")  # warm-up: the first call with stages allocates their memory
    frame = pipeline.run(sample, "kitti2015")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        sink = RerunSink(Path(tmp) / "bench.rrd", None)
        sink.log_frame(0, frame)
        path = sink.finish_file()
        log_s = time.perf_counter() - t0
        size_mb = path.stat().st_size / 1e6
        sink = RerunSink(Path(tmp) / "next.rrd", None)
        sink.log_frame(0, frame)
        t0 = time.perf_counter()
        sink.log_frame(1, frame)
        log_next_s = time.perf_counter() - t0
        sink.finish_file()
    return {
        "log_s": log_s,
        "log_next_s": log_next_s,
        "rrd_mb": size_mb,
        "inference_s": frame.timings.get("method", float("nan")),
        "diagnostics_s": sum(frame.timings.get(k, 0.0) for k in ("views", "metrics", "volumes", "clouds")),
    }
