"""Where one MSCVNet prediction's time, arithmetic and memory traffic go (`mscv bench --profile`).

Each part of the network down to `depth` levels of modules (e.g. `hourglass1.down1`) is timed on
the model as it runs (accelerated, `inference.load_model`), with forward hooks around every call,
and given:

- FLOPs: `torch.utils.flop_counter` on the plain network of the same configuration (convolutions
  and matrix products; the banded products of the census, correlation and box-filter volumes count
  their zero bands too, and the 3x3 convolutions the accelerated network runs by Winograd's
  method count as direct ones, so these are upper bounds and a part's GFLOP/s can pass the
  machine's peak),
- bytes moved: what it reads and writes at its boundary (its tensor inputs, outputs and
  parameters, each once: a lower bound on its memory traffic),
- achieved GFLOP/s and arithmetic intensity (FLOP per byte): a part far below the machine's peak
  with an intensity of a few FLOP/byte is memory-bound (normalisation, layout changes); one with
  a high intensity and a low rate is a kernel that does not use the vector units well.

What no module holds (input preparation, the census transform, the left-right check) is the
"(rest)" row of each forward pass. Timings are medians over `repeats` passes; hooks add a few
microseconds per call.
"""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from mscv_viz.inference import image_to_tensor, run_model
from mscv_viz.model.mscvnet import MSCVNet

REST = "(rest)"


@dataclass(frozen=True)
class PartProfile:
    """One part of the network in one forward pass."""

    name: str  # module path, e.g. "hourglass1.down1"; REST for what no module holds
    seconds: float  # median over the passes, every call of the part summed
    gflop: float
    mbytes: float  # bytes read and written at the part's boundary, MB
    calls: int

    @property
    def gflops(self) -> float:
        return self.gflop / self.seconds if self.seconds > 0 else 0.0

    @property
    def flop_per_byte(self) -> float:
        return self.gflop * 1e9 / (self.mbytes * 1e6) if self.mbytes > 0 else 0.0


def _parts(model: nn.Module, depth: int) -> dict[str, nn.Module]:
    """Module path -> module for every module 1 to `depth` levels down."""
    return {name: m for name, m in model.named_modules() if name and name.count(".") < depth}


def _parent(name: str) -> str:
    return name.rsplit(".", 1)[0] if "." in name else ""


def _tensor_bytes(x) -> int:
    if isinstance(x, torch.Tensor):
        return x.numel() * x.element_size()
    if isinstance(x, (list, tuple)):
        return sum(_tensor_bytes(v) for v in x)
    if isinstance(x, dict):
        return sum(_tensor_bytes(v) for v in x.values())
    return 0


def part_flops(model: MSCVNet, left: np.ndarray, right: np.ndarray, depth: int) -> dict[str, float]:
    """GFLOP per part (module path as in `_parts`; "" the whole pass) of one forward pass of the
    plain network (model/, as written: the accelerated one runs the same arithmetic inside
    operators a FLOP counter cannot see into; FLOPs do not depend on the weights)."""
    from torch.utils.flop_counter import FlopCounterMode

    plain = MSCVNet(model.config, model.normalisation).eval()
    counter = FlopCounterMode(display=False, depth=depth + 1)
    with counter, torch.no_grad():
        plain(image_to_tensor(left), image_to_tensor(right))
    counts = counter.get_flop_counts()
    prefix = type(plain).__name__ + "."
    out = {}
    for key, ops in counts.items():
        if key.startswith(prefix):
            out[key[len(prefix) :]] = sum(ops.values()) / 1e9
    out[""] = sum(counts.get("Global", {}).values()) / 1e9
    return out


def profile_parts(
    model: MSCVNet, left: np.ndarray, right: np.ndarray, precision: str = "fp32", depth: int = 2, repeats: int = 3
) -> list[PartProfile]:
    """Every part's time, FLOPs and bytes for one prediction (`run_model`), largest time first,
    then REST. The first pass warms up and is not counted."""
    parts = _parts(model, depth)
    seconds: dict[str, list[float]] = defaultdict(list)
    current: dict[str, float] = defaultdict(float)
    calls: dict[str, int] = defaultdict(int)
    moved: dict[str, int] = defaultdict(int)
    started: dict[str, float] = {}
    handles = []
    counting = {"on": False}

    def before(name):
        def hook(_module, _inputs):
            started[name] = time.perf_counter()

        return hook

    def after(name, module):
        params = sum(p.numel() * p.element_size() for p in module.parameters())

        def hook(_module, inputs, output):
            current[name] += time.perf_counter() - started.pop(name)
            if counting["on"]:
                calls[name] += 1
                moved[name] += _tensor_bytes(inputs) + _tensor_bytes(output) + params

        return hook

    for name, module in parts.items():
        handles.append(module.register_forward_pre_hook(before(name)))
        handles.append(module.register_forward_hook(after(name, module)))
    totals = []
    try:
        for i in range(repeats + 1):
            current.clear()
            counting["on"] = i == 1  # bytes and calls from one pass
            t0 = time.perf_counter()
            run_model(model, left, right, precision=precision)
            total = time.perf_counter() - t0
            if i == 0:
                continue
            totals.append(total)
            for name in parts:
                seconds[name].append(current.get(name, 0.0))
    finally:
        for h in handles:
            h.remove()
    flops = part_flops(model, left, right, depth)
    inclusive = {name: float(np.median(seconds[name])) for name in parts if calls[name]}
    # A part's own share: its time, FLOPs and bytes less those of its children that ran as modules
    # (the accelerated network runs some blocks' layers inside one fused operator: then the block
    # is the finest part it shows).
    children: dict[str, list[str]] = defaultdict(list)
    for name in inclusive:
        children[_parent(name)].append(name)
    rows = []
    for name, t in inclusive.items():
        kids = children.get(name, [])
        own_t = t - sum(inclusive[k] for k in kids)
        own_f = flops.get(name, 0.0) - sum(flops.get(k, 0.0) for k in kids)
        own_b = moved[name] if not kids else 0
        label = f"{name} (own)" if kids else name
        if kids and own_t < 1e-4 and own_f < 1e-3:
            continue
        rows.append(PartProfile(label, max(0.0, own_t), max(0.0, own_f), own_b / 1e6, calls[name]))
    top = [name for name in inclusive if "." not in name]
    rest_s = float(np.median(totals)) - sum(inclusive[n] for n in top)
    rest_gflop = max(0.0, flops.get("", 0.0) - sum(flops.get(n, 0.0) for n in top))
    rows.sort(key=lambda r: -r.seconds)
    rows.append(PartProfile(REST, max(0.0, rest_s), rest_gflop, 0.0, 0))
    return rows


def profile_table(rows: list[PartProfile], peak_gflops: float | None = None) -> str:
    """The rows as a markdown table with each part's share of the total time."""
    total = sum(r.seconds for r in rows)
    head = "| part | ms | share | GFLOP | MB moved | GFLOP/s | FLOP/byte |"
    lines = [head, "|---|---|---|---|---|---|---|"]
    for r in rows:
        share = 100 * r.seconds / total if total else 0.0
        moved = f"{r.mbytes:.0f}" if r.mbytes else "-"
        intensity = f"{r.flop_per_byte:.1f}" if r.mbytes else "-"
        cells = (
            r.name,
            f"{1e3 * r.seconds:.1f}",
            f"{share:.1f} %",
            f"{r.gflop:.2f}",
            moved,
            f"{r.gflops:.1f}",
            intensity,
        )
        lines.append("| " + " | ".join(cells) + " |")
    gflop = sum(r.gflop for r in rows)
    lines.append(f"| **total** | {1e3 * total:.1f} | 100 % | {gflop:.2f} | | {gflop / total if total else 0:.1f} | |")
    if peak_gflops:
        lines.append("")
        lines.append(f"fp32 matrix-product peak measured here: {peak_gflops:.0f} GFLOP/s")
    return "\n".join(lines)


def profile_json(rows: list[PartProfile]) -> list[dict]:
    return [asdict(r) | {"gflops": r.gflops, "flop_per_byte": r.flop_per_byte} for r in rows]
