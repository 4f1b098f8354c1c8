"""`linetracer-collect`: record trajectory datasets (see `collect.config.CollectConfig` for the flags).

    linetracer-collect --out data/lt.zarr --variants base,variant1,variant2,variant3,junction \\
        --episodes 8 --steps 1000 --seed 0 --workers 2

Errors (bad flags, a dataset of another config at --out, a corrupt store) are one line on stderr
and a non-zero exit status; nothing already written is touched.
"""

from __future__ import annotations

import logging
import shlex
import sys
from collections.abc import Sequence

from collect.config import CollectConfig
from commandline import EXIT_INTERRUPTED, run_command

PROG = "linetracer-collect"


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(PROG, CollectConfig, argv, lambda cfg: _collect(cfg, argv))


def _collect(cfg: CollectConfig, argv: Sequence[str] | None) -> int:
    logging.basicConfig(level=logging.INFO, format=f"{PROG}: %(message)s")
    from collect.inspect import format_summary
    from collect.runner import CollectInterrupted, run

    try:  # a bad path or a corrupt store (DatasetError) exits 2, a full disk 1: run_command's convention
        summary = run(cfg)
    except KeyboardInterrupt as err:  # Ctrl-C: what is committed stays; 130 = 128 + SIGINT
        done = f"{err}" if isinstance(err, CollectInterrupted) else "committed episodes are kept"
        again = shlex.join([PROG, *(sys.argv[1:] if argv is None else argv)])
        print(f"{PROG}: interrupted: {done}; run the same command to resume: {again}", file=sys.stderr)
        return EXIT_INTERRUPTED
    now = summary["recorded_now"]
    rate = now["frames"] / now["seconds"] if now["seconds"] > 0 else 0.0
    print(format_summary(summary))
    print(f"recorded now: {now['episodes']} episodes, {now['frames']} frames in {now['seconds']:.1f} s "
          f"({rate:.0f} frames/s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
