"""``anchorhoi-sim batch MANIFEST --out DIR`` and ``anchorhoi-sim batch --make-manifest DIR``."""

from __future__ import annotations

import argparse
import os
import shutil
import sys

DESCRIPTION = """\
Run every clip of MANIFEST through compose -> contacts -> track -> check, one clip per CPU, into
DIR/CLIP: the run directory 'track' writes (motion.npz, scene/, contacts.json, solver_log.json,
report.json/.html, batch.json), which check, export and replay open. MANIFEST is a CSV (header row) or
JSON list with one clip per row; relative paths resolve against the manifest's directory. Columns:
{columns}

Resumable: a clip whose run directory is finished (from the same row) is skipped, so a rerun after a
crash or kill -9 runs only the clips not finished. Failure-isolated: a clip that fails records its
one-line error and the others go on. Prints a summary table and writes DIR/summary.csv; each clip's
commands and output are in DIR/logs/CLIP.log. Exit 0 when every clip finished and passed its physics
check, 1 when one failed (an error row or a failed check), 2 on a bad manifest or DIR.

Backends: Ray (pip install "anchorhoi-sim[batch]"; a local instance by default, --address for a
cluster whose nodes see the same paths), else a local process pool."""


def _cmd_batch(args: argparse.Namespace) -> int:
    from anchorhoi_sim.errors import InputError

    if args.make_manifest:
        if args.manifest or args.out:
            raise InputError("--make-manifest", "prints a manifest; give it without MANIFEST and --out")
        from anchorhoi_sim.batch.manifest import make_manifest, manifest_csv

        sys.stdout.write(manifest_csv(make_manifest(args.make_manifest, args.interaction)))
        return 0
    if args.interaction:
        raise InputError("--interaction", "goes with --make-manifest (a manifest row names its own interaction)")
    if not args.manifest or not args.out:
        raise InputError("batch", "give MANIFEST and --out DIR (or --make-manifest DIR)")
    from anchorhoi_sim.batch.backends import resolve_backend, usable_cpus
    from anchorhoi_sim.batch.manifest import read_manifest
    from anchorhoi_sim.batch.runner import prepare_out, run_batch
    from anchorhoi_sim.batch.summary import format_summary, totals_line, write_summary
    from anchorhoi_sim.outputs import MANIFEST_NAME

    clips = read_manifest(args.manifest)
    backend = resolve_backend(args.backend, args.address)
    jobs = args.jobs or usable_cpus()
    fresh = not os.path.lexists(args.out)
    out = prepare_out(args.out)
    unit = ("Ray worker" if backend == "ray" else "worker process") + ("" if jobs == 1 else "s" if backend == "ray" else "es")
    where = f"the Ray cluster at {args.address}" if args.address else f"{jobs} local {unit}"
    print(f"batch: {len(clips)} clip(s) from {args.manifest} into {out} on {where}", flush=True)
    try:
        rows, wall = run_batch(clips, out, backend=backend, jobs=jobs, address=args.address,
                               echo=lambda line: print(line, flush=True))
    except InputError:
        if fresh and {p.name for p in out.iterdir()} <= {MANIFEST_NAME}:
            shutil.rmtree(out)            # nothing ran (e.g. Ray did not start): leave no output behind
        raise
    except KeyboardInterrupt:
        print(f"anchorhoi-sim: interrupted; the finished clips in {out} are kept, the others left nothing: "
              "rerun the same command to finish", file=sys.stderr)
        return 130
    path = write_summary(out, rows)
    print("\n" + format_summary(rows))
    print(f"\n{totals_line(rows, wall)}\nwrote {path}")
    bad = any(r["status"] == "error" or r.get("check") == "FAIL" for r in rows)
    return 1 if bad else 0


def register(subparsers) -> None:
    from anchorhoi_sim.batch.backends import BACKENDS
    from anchorhoi_sim.batch.manifest import COLUMNS
    from anchorhoi_sim.cli import bounded

    b = subparsers.add_parser("batch", help="a manifest of clips through the whole pipeline (Ray or a process pool)",
                              description=DESCRIPTION.format(columns="\n".join(f"  {k:<13} {v}" for k, v in COLUMNS.items())),
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    b.add_argument("manifest", nargs="?", metavar="MANIFEST", help="clips to run: a .csv or .json manifest")
    b.add_argument("--out", metavar="DIR", help="batch directory: new, empty, or an earlier batch's (resumed)")
    b.add_argument("--backend", choices=BACKENDS, default="auto",
                   help="ray, process (a local pool), or auto (default): Ray when it is installed")
    b.add_argument("--jobs", type=bounded(int, 1, 4096), metavar="N",
                   help="clips at a time on this machine (default: its usable CPUs); with --address the "
                        "cluster's CPUs decide")
    b.add_argument("--address", metavar="HOST:PORT",
                   help="join this Ray cluster (ray start --head ...) instead of starting a local instance")
    b.add_argument("--make-manifest", metavar="DIR",
                   help="print a manifest (CSV, absolute paths) of the clip directories under DIR (each with "
                        "camera.json, keypoints/, static_hoi.json, object.obj, optional masks/) and exit")
    b.add_argument("--interaction", metavar="VERB|PREFIX=VERB,...",
                   help="with --make-manifest: every clip's interaction, or per clip-name prefix, e.g. "
                        "plasticbox=carry,woodchair=lift,hold (a bare VERB is the default)")
    b.set_defaults(func=_cmd_batch)
