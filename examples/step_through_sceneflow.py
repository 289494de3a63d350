"""Step through a Scene Flow folder: every pair on the Rerun `frame` timeline of one recording.

    python examples/step_through_sceneflow.py --root DIR/FlyingThings3D
    python examples/step_through_sceneflow.py --root DIR --split TEST --limit 20 --method sgbm
    rerun outputs/sceneflow.rrd                                                # drag the frame slider

Cost volumes are left out unless --volumes (each 960x540 pair adds ~80 MB).
"""

import argparse
from pathlib import Path

from tqdm import tqdm

from mscv_viz.datasets import open_dataset
from mscv_viz.pipeline import Pipeline, ViewerOptions
from mscv_viz.sinks.rerun_sink import RerunSink

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument(
    "--root",
    type=Path,
    required=True,
    help="Scene Flow subset folder (FlyingThings3D, Driving, Monkaa) or a folder of them",
)
parser.add_argument("--split", default=None, help="TRAIN, TEST or both (default)")
parser.add_argument("--limit", type=int, default=None, help="only the first N pairs")
parser.add_argument("--method", default="mscvnet", choices=("mscvnet", "sgbm", "sgbm3way"))
parser.add_argument("--weights", default=None, help="checkpoint; default the shipped weights; 'untrained'")
parser.add_argument("--volumes", action="store_true", help="also log the cost volumes")
parser.add_argument("--rrd", type=Path, default=Path("outputs/sceneflow.rrd"), help="recording to write")
args = parser.parse_args()

dataset = open_dataset("sceneflow", args.root, args.split)
pipeline = Pipeline(
    ViewerOptions(method=args.method, weights=args.weights, log_volumes=args.volumes, max_depth_m=200.0)
)  # Scene Flow depth is in arbitrary units (f = 1050 px, B = 1)
args.rrd.parent.mkdir(parents=True, exist_ok=True)
sink = RerunSink(args.rrd)
for i in tqdm(range(min(len(dataset), args.limit or len(dataset))), desc="pairs", unit="pair"):
    frame = pipeline.run(dataset[i], "sceneflow")
    sink.log_frame(i, frame)
    tqdm.write(f"{i}: {frame.name}  EPE {frame.metrics.get('epe', float('nan')):.2f} px")
print(f"wrote {sink.finish_file()}")
