"""Export a cleaned, coloured PLY of a scene for a stakeholder (MeshLab, CloudCompare, Blender).

python examples/export_cleaned_ply.py                                     # the bundled KITTI sample
python examples/export_cleaned_ply.py --left L.png --right R.png --calib calib.txt --out scene.ply
"""

import argparse
from pathlib import Path

from mscv_viz.datasets import SAMPLE_ROOT, StereoSample, open_dataset
from mscv_viz.datasets.calibration import read_calib
from mscv_viz.io.images import read_pair
from mscv_viz.pipeline import Pipeline, ViewerOptions
from mscv_viz.sinks.open3d_sink import CleanupOptions, export_cloud

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--left", type=Path, help="left image (default: the bundled KITTI sample)")
parser.add_argument("--right", type=Path, help="right image")
parser.add_argument("--calib", type=Path, help="KITTI or Middlebury calibration file (else a default camera)")
parser.add_argument("--method", default="mscvnet", choices=("mscvnet", "sgbm", "sgbm3way"))
parser.add_argument("--weights", default=None, help="checkpoint; default the shipped weights; 'untrained'")
parser.add_argument("--max-depth", type=float, default=40.0, help="drop points farther than this, m")
parser.add_argument("--voxel", type=float, default=0.05, help="voxel size, m (0: keep every point)")
parser.add_argument("--out", type=Path, default=Path("outputs/scene-clean.ply"), help="PLY to write")
args = parser.parse_args()

if args.left:
    left, right = read_pair(args.left, args.right)
    sample = StereoSample(args.left.stem, left, right, calib=read_calib(args.calib) if args.calib else None)
else:
    sample = open_dataset("kitti2015", SAMPLE_ROOT)[0]

frame = Pipeline(
    ViewerOptions(method=args.method, weights=args.weights, max_depth_m=args.max_depth, log_volumes=False)
).run(sample)
if frame.calib_warning:
    print(f"warning: {frame.calib_warning}")
args.out.parent.mkdir(parents=True, exist_ok=True)
path, n = export_cloud(args.out, frame.cloud, CleanupOptions(voxel_m=args.voxel, outlier_neighbors=20, outlier_std=2.0))
print(f"wrote {path}: {n} of {len(frame.cloud)} points after voxel {args.voxel} m and outlier removal")
