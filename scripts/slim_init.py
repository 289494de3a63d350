"""Start a narrower preset from a trained network's weights, as each lighter network began.

    python scripts/slim_init.py --weights mscvnet-lite-thin --preset mscvnet-lite-lean --out runs/init.pt

Every tensor whose name and shape the two networks share is copied. Where the target's
traditional network has a narrower hidden 1x1 convolution after the census / AD stack, it keeps
the source's hidden channels that matter most to the next layer (the norm's scale and shift
times the next convolution's weights on that channel), their rows of the first convolution and
their columns of the second. Parameters without a partner keep their fresh initialisation and
are listed. `mscv train --init-from OUT --no-reinit` then trains it (docs/runs.md).
"""

from __future__ import annotations

import argparse

from mscv_viz.config import preset
from mscv_viz.inference import weights_path
from mscv_viz.model.checkpoint import read_checkpoint, save_checkpoint
from mscv_viz.model.mscvnet import MSCVNet
from mscv_viz.model.slim import slim_state
from mscv_viz.model.traditional import Normalisation


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", default="mscvnet-lite-thin", help="the trained network to start from (name or .pt)")
    p.add_argument("--preset", default="mscvnet-lite-lean", help="the narrower preset")
    p.add_argument("--out", required=True, help="where to write the starting checkpoint")
    args = p.parse_args()
    source = read_checkpoint(weights_path(args.weights))
    target = MSCVNet(preset(args.preset), Normalisation(**source["normalisation"]))
    state, fresh = slim_state(source["state_dict"], target)
    target.load_state_dict(state)
    provenance = {"init": f"scripts/slim_init.py --weights {args.weights} --preset {args.preset}"}
    save_checkpoint(args.out, target, provenance=provenance)
    print(f"wrote {args.out}: {len(state) - len(fresh)} tensors from {args.weights}, {len(fresh)} fresh")
    for name in fresh:
        print(f"  fresh: {name}")


if __name__ == "__main__":
    main()
