"""Command-line parsing shared by the entry points: tyro, with its errors reduced to one line."""

from __future__ import annotations

import contextlib
import io
import re
import sys
from collections.abc import Sequence
from typing import TypeVar

T = TypeVar("T")
_BOX = re.compile(r"[\u2500-\u257f]")  # rich's box-drawing characters


def parse(cls: type[T], argv: Sequence[str] | None, prog: str) -> T:
    """tyro's parse of `argv` into `cls`; a parse or validation error becomes one line on stderr and
    exit status 2 (tyro itself draws a multi-line box)."""
    # Imported here: spawned collection workers import the command's module (this one among them) and
    # need no parser (tyro takes ~70 ms to import).
    import tyro

    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            return tyro.cli(cls, args=list(sys.argv[1:] if argv is None else argv), prog=prog)
    except SystemExit as exc:
        if exc.code not in (0, None):
            message = _first_message(captured.getvalue()).replace(f"Error parsing {cls.__name__}: ", "")
            print(f"{prog}: error: {message}", file=sys.stderr)
            raise SystemExit(2) from None
        sys.stderr.write(captured.getvalue())
        raise


def _first_message(text: str) -> str:
    """The first paragraph of tyro's error box, as one line."""
    lines, started = [], False
    for raw in text.splitlines():
        stripped = raw.strip()
        content = _BOX.sub("", stripped).strip()
        if stripped.startswith("\u256d"):  # the box's top edge carries its title
            started = True
            continue
        if started and not content:
            if lines:
                break  # a divider or the bottom edge ends the first paragraph
            continue
        if started:
            lines.append(content)
    return " ".join(lines) or " ".join(text.split()) or "invalid arguments"
