"""Inspect one KITTI pair's cost volumes: which volume alone would have been right where.

python examples/inspect_kitti_cost_volumes.py                      # the bundled sample
python examples/inspect_kitti_cost_volumes.py --root DIR/kitti2015 --index 1
rerun outputs/kitti_cost_volumes.rrd                               # then open the 'Cost volumes' tab
"""

import argparse
from pathlib import Path

from mscv_viz.datasets import SAMPLE_ROOT, open_dataset
from mscv_viz.pipeline import Pipeline, ViewerOptions
from mscv_viz.sinks.rerun_sink import RerunSink

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--root", type=Path, default=SAMPLE_ROOT, help="KITTI 2015 folder (default: bundled sample)")
parser.add_argument("--index", type=int, default=0, help="pair index (default 0)")
parser.add_argument("--weights", default=None, help="checkpoint; default the shipped weights; 'untrained'")
parser.add_argument("--pixel", default=None, help="X,Y of a pixel whose curves to print (default: the worst error)")
parser.add_argument("--rrd", type=Path, default=Path("outputs/kitti_cost_volumes.rrd"), help="recording to write")
args = parser.parse_args()

sample = open_dataset("kitti2015", args.root)[args.index]
pixels = (tuple(int(v) for v in args.pixel.split(",")),) if args.pixel else ()
frame = Pipeline(ViewerOptions(weights=args.weights, pixels=pixels)).run(sample, "kitti2015")

print(frame.metrics_markdown())  # includes the winner-take-all score of each volume alone
curves = frame.curves[0]
print(f"\ncurves at {curves.label}: true {curves.true_disparity:.1f} px, predicted {curves.predicted_disparity:.1f} px")
for c in curves.curves:
    print(f"  {c.name:8s} ({c.polarity:10s}) best at {c.best_disparity_px:5.1f} px")

args.rrd.parent.mkdir(parents=True, exist_ok=True)
sink = RerunSink(args.rrd)
sink.log_frame(0, frame)
print(f"\nwrote {sink.finish_file()}: open it with `rerun {args.rrd}`")
