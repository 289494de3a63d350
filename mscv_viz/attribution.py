"""Why the network got a pair's pixels wrong: one forward pass with its stages, scored by the
dataset's error rule, each wrong pixel given its cause (`diagnostics.why_wrong`), and the shares
summed over a dataset (`mscv eval --why`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mscv_viz.comparison import ERROR_RULES, pixel_errors
from mscv_viz.diagnostics.frame import refinement_maps, usable_ground_truth
from mscv_viz.diagnostics.mask import mask_debug
from mscv_viz.diagnostics.volumes import Volume, logits_volume, volumes_from_stages
from mscv_viz.diagnostics.why_wrong import CAUSES, NOT_TESTABLE, WhyWrong, why_wrong
from mscv_viz.metrics import metric_family


@dataclass
class PairWhy:
    """One pair's final disparity and the causes of its wrong pixels (None without ground truth)."""

    name: str
    prediction: np.ndarray  # (H, W) float32 px, after the left-right check and fill
    network: np.ndarray  # (H, W) float32 px, the network's own disparity before them
    why: WhyWrong | None
    volumes: list[Volume]
    logits: Volume | None


def network_why(model, sample, dataset_name: str, precision: str = "auto", mask_eps: float = 1.0) -> PairWhy:
    """Run `model` on `sample` with its stages and find why each wrong pixel is wrong."""
    from mscv_viz.inference import disparity_to_numpy, run_model

    out = run_model(model, sample.left, sample.right, return_stages=True, precision=precision)
    prediction = disparity_to_numpy(out, fill=True)
    network = out.disparity[0, 0].float().cpu().numpy()
    volumes, logits = volumes_from_stages(out.stages), logits_volume(out.stages)
    gt = usable_ground_truth(sample.disparity)
    if gt is None:
        return PairWhy(sample.name, prediction, network, None, volumes, logits)
    mask = mask_debug(prediction, gt, mask_eps).mask
    unrefined = refinement_maps(out.stages, network.shape).get("unrefined_disparity")
    why = pair_causes(
        sample, dataset_name, prediction, network, gt, volumes, logits, model.config.max_disp, mask, unrefined
    )
    return PairWhy(sample.name, prediction, network, why, volumes, logits)


def pair_causes(
    sample,
    dataset_name: str,
    prediction: np.ndarray,
    network: np.ndarray,
    ground_truth: np.ndarray,
    volumes: list[Volume],
    logits: Volume | None,
    max_disp: float,
    mask: np.ndarray,
    unrefined: np.ndarray | None = None,
) -> WhyWrong:
    """`why_wrong` of one pair's final and network disparities (and, for a refining network, its
    disparity before the refinement, `refinement_maps`), each scored by the dataset's rule
    (`comparison.pixel_errors`): what the viewer's pipeline and `network_why` share."""
    _, wrong = pixel_errors(dataset_name, prediction, sample)
    _, network_wrong = pixel_errors(dataset_name, network, sample)
    unrefined_wrong = pixel_errors(dataset_name, unrefined, sample)[1] if unrefined is not None else None
    return why_wrong(
        wrong,
        ground_truth,
        volumes,
        network_wrong=network_wrong,
        logits=logits,
        max_disp=float(max_disp),
        ground_truth_noc=sample.disparity_noc,
        ground_truth_right=sample.disparity_right,
        mask=mask,
        unrefined_wrong=unrefined_wrong,
    )


class WhyTally:
    """The causes of a dataset's wrong pixels summed pair by pair (`add`), as `report` gives them."""

    def __init__(self, dataset_name: str):
        self.dataset_name = dataset_name
        self.pairs: list[dict] = []
        self.counts = dict.fromkeys(CAUSES, 0)
        self.on_mask = dict.fromkeys(CAUSES, 0.0)
        self.occlusion_untested: list[str] = []  # pairs without a non-occluded mask or right-view truth
        self.refinement = False  # some pair's network refines (its summaries list the refinement cause)

    def add(self, result: PairWhy) -> None:
        if result.why is None:
            return
        pair_counts = result.why.counts()
        mask_shares = result.why.discontinuity_shares()
        row = {"name": result.name, "wrong": sum(pair_counts.values()), "counts": pair_counts}
        if not result.why.occlusion_tested:
            row["occlusion"] = NOT_TESTABLE
            self.occlusion_untested.append(result.name)
        self.refinement |= result.why.refinement_tested
        self.pairs.append(row)
        for c in CAUSES:
            self.counts[c] += pair_counts[c]
            self.on_mask[c] += mask_shares[c] * pair_counts[c]

    def report(self) -> dict:
        """Per pair and over the dataset: wrong pixels per cause, their shares (%), and the share (%)
        of each cause's pixels on the discontinuity mask. JSON-ready."""
        total = sum(self.counts.values())
        return {
            "dataset": self.dataset_name,
            "rule": ERROR_RULES[metric_family(self.dataset_name)],
            "wrong_pixels": total,
            # Pairs whose occluded wrong pixels went to the later causes: occlusion was not testable there.
            "occlusion_untested_pairs": list(self.occlusion_untested),
            "refinement": self.refinement,
            "share_percent": {c: (100.0 * n / total if total else 0.0) for c, n in self.counts.items()},
            "on_mask_percent": {
                c: (100.0 * self.on_mask[c] / self.counts[c] if self.counts[c] else 0.0) for c in CAUSES
            },
            "pairs": self.pairs,
        }


def explaining_predictor(model, dataset_name: str, tally: WhyTally, precision: str = "auto"):
    """sample -> the network's final disparity (as `mscv eval` scores it), adding the pair's causes
    to `tally` on the way: evaluation and attribution from one forward pass per pair."""

    def predict(sample) -> np.ndarray:
        result = network_why(model, sample, dataset_name, precision)
        tally.add(result)
        return result.prediction

    return predict


def dataset_why(model, dataset_name: str, dataset, precision: str = "auto", progress: bool = True) -> dict:
    """`WhyTally.report` of every pair of `dataset`."""
    from tqdm import tqdm

    tally = WhyTally(dataset_name)
    for i in tqdm(range(len(dataset)), desc=f"why {dataset_name}", unit="pair", disable=not progress):
        tally.add(network_why(model, dataset[i], dataset_name, precision))
    return tally.report()


def why_table(report: dict) -> str:
    """Markdown: per cause the share of the dataset's wrong pixels and the share on the mask;
    "not testable" for occlusion where no pair could test it, and a note naming the pairs that
    could not where only some could."""
    lines = [
        f"# why wrong: {report['dataset']} ({report['wrong_pixels']} wrong pixels; wrong = {report['rule']})",
        "",
        "| cause | share of wrong pixels | of which on the discontinuity mask |",
        "|---|---|---|",
    ]
    untested = report.get("occlusion_untested_pairs", [])
    none_tested = bool(untested) and len(untested) == len(report["pairs"])
    for c in CAUSES:
        if c == "refinement" and not report.get("refinement", False):
            continue
        if c == "occluded" and none_tested:
            lines.append(f"| {c} | {NOT_TESTABLE} | - |")
            continue
        lines.append(f"| {c} | {report['share_percent'][c]:.1f} % | {report['on_mask_percent'][c]:.1f} % |")
    if untested:
        named = ", ".join(untested[:5]) + (", ..." if len(untested) > 5 else "")
        which = "any pair" if none_tested else f"{len(untested)} of {len(report['pairs'])} pairs ({named})"
        lines += [
            "",
            f"Occlusion is not testable on {which}: no non-occluded mask nor right-view truth; their "
            "occluded wrong pixels are counted under the later causes.",
        ]
    return "\n".join(lines)
