"""MSCVNet's interactive viewer: every stage in Rerun, the point cloud in Viser, PLY via Open3D.

    python app.py                                   # bundled KITTI sample, served on 127.0.0.1
    python app.py --no-serve --rrd out.rrd          # log, write the files, exit
    python app.py --dataset kitti2015 --root DIR --all
    python app.py --left L.png --right R.png --gt G.png --calib calib.txt --pixel 600,300

Errors the user can fix print one line on stderr and exit with code 2 (--debug: traceback).
"""

from __future__ import annotations

import logging
import signal
import sys


def main(argv: list[str] | None = None) -> int:
    from mscv_viz.app import build_parser

    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO, format="app: %(message)s")

    def terminate(signum, _frame):
        raise KeyboardInterrupt  # stop the servers the same way Ctrl-C does

    previous = signal.signal(signal.SIGTERM, terminate)
    from mscv_viz.app import run_app
    from mscv_viz.errors import MscvError
    from mscv_viz.hardware import keep_freed_memory

    keep_freed_memory()  # the viewer runs the network pair after pair: keep its volumes' memory mapped

    try:
        return run_app(args)
    except MscvError as e:
        if args.debug:
            raise
        print(f"app.py: error: {e}", file=sys.stderr)
        return 2
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
