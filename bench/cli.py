"""`linetracer-bench WHAT [flags]`: run one benchmark module from `bench/`.

Each benchmark lives in `bench/<what>.py` and exposes `main(argv)`. They are benchmarks, not tests:
they print figures and ratios against a baseline measured in the same run.
"""

import importlib
import sys

from commandline import EXIT_USAGE, fail

BENCHMARKS = {
    "sim": "bench.sim",
    "env": "bench.env",
    "model": "bench.model",
    "collect": "bench.collect",
    "train": "bench.train",
    "live": "bench.live",
    "generalise": "bench.generalise",
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in BENCHMARKS:
        known = ", ".join(sorted(BENCHMARKS))
        if argv and argv[0] not in ("-h", "--help"):
            return fail("linetracer-bench", f"unknown benchmark {argv[0]!r} (known: {known})", EXIT_USAGE)
        print(f"usage: linetracer-bench {{{known}}} [flags]   (flags: linetracer-bench WHAT --help)")
        return 0
    module = importlib.import_module(BENCHMARKS[argv[0]])
    return int(module.main(argv[1:]) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
