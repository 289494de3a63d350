import sys

from mscv_viz.cli import main

sys.exit(main())
