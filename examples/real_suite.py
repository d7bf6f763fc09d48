"""Run every real captured case through the user's commands and print one row per case and the medians.

    python examples/real_suite.py                       # ../shared/real, with and without masks
    python examples/real_suite.py ../shared/real --masks yes --only plasticbox --work /tmp/suite

Scores are defined in :mod:`anchorhoi_sim.bench.real_suite`; ``gt.npz`` is read only to score.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from anchorhoi_sim.bench.real_suite import COLUMNS, run_suite, suite_table

DEFAULT_ROOT = Path(__file__).resolve().parents[1].parent / "shared" / "real"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("root", nargs="?", default=str(DEFAULT_ROOT), help="directory of case directories")
    ap.add_argument("--masks", choices=("yes", "no", "both"), default="both", help="track with object masks")
    ap.add_argument("--only", help="only cases whose name contains this")
    ap.add_argument("--work", help="keep every case's scene, contacts and runs here (default: a temporary directory)")
    ap.add_argument("--json", help="also write the rows to this JSON file")
    args = ap.parse_args(argv)
    root = Path(args.root)
    if not root.is_dir():
        print(f"real_suite: {root}: no such directory", file=sys.stderr)
        return 2
    masks = {"yes": (True,), "no": (False,), "both": (True, False)}[args.masks]
    print("  ".join(h for _, h, _ in COLUMNS), flush=True)
    with tempfile.TemporaryDirectory(prefix="real_suite_") as tmp:
        work = Path(args.work).absolute() if args.work else Path(tmp)
        rows = run_suite(root, work, masks=masks, only=args.only, echo=lambda line: print(line, flush=True))
    print("\n" + suite_table(rows))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
