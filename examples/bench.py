"""Run the tracking benchmark and print its tables.

    python examples/bench.py [--scenario sit|carry|push|all] [--frames 150] [--no-baselines]
"""

from __future__ import annotations

import sys

from anchorhoi_sim.cli import main

if __name__ == "__main__":
    import anchorhoi_sim.cli as cli

    cli.COMMAND_MODULES = tuple(dict.fromkeys(cli.COMMAND_MODULES + ("anchorhoi_sim.cli_track",)))
    sys.exit(main(["bench", *sys.argv[1:]]))
