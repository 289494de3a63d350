"""Entry point for the DDP test, run under torchrun (not collected by pytest)."""

import sys

from mscv_viz.train.recipe import TrainConfig
from mscv_viz.train.trainer import train

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from test_trainer import TINY  # noqa: E402

if __name__ == "__main__":
    train(TrainConfig.from_dict({**TINY.to_dict(), "steps": 3}), sys.argv[1], progress=False)
