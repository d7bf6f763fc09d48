"""``python -m anchorhoi_sim``: the same command line as ``anchorhoi-sim``."""

import sys

from anchorhoi_sim.cli import main

sys.exit(main())
