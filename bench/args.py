"""The benchmarks' argument parser: argparse with the commands' one-line error (`PROG: error: ...`, exit 2),
instead of argparse's usage block followed by the error."""

from __future__ import annotations

import argparse
import sys


class ArgumentParser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's hook for a bad flag
        print(f"{self.prog}: error: {message} (--help lists the flags)", file=sys.stderr)
        raise SystemExit(2)
