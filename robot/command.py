"""The shape of every `linetracer-*` command: parse (tyro) -> validate -> run -> at most one line on error.

    def main(argv=None) -> int:
        return run_command(PROG, SimCommand, argv, _run)   # _run(cfg) prints its results

Exit status, the same for all commands (README "Exit codes"):

| status | meaning |
|---|---|
| 0 | done |
| 1 | failed at run time: training diverged, a worker crashed, a disk filled (`RuntimeError`, `OSError`) |
| 2 | usage error: a bad flag, a missing or corrupt input file, an impossible value (`ValueError`, `FileNotFoundError`) |
| 130 | interrupted (Ctrl-C, 128 + SIGINT) |

Errors are one line on stderr, `PROG: error: ...`; an exception of any other kind is a bug and keeps its
traceback. It lives in robot/, the lowest package, because robot's own commands use it; packages that may
not import robot (train) reach it through `collect.parsing`.
"""

from __future__ import annotations

import contextlib
import io
import re
import sys
from collections.abc import Callable, Sequence
from typing import TypeVar

T = TypeVar("T")

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
USAGE_ERRORS: tuple[type[BaseException], ...] = (ValueError, FileNotFoundError, NotADirectoryError, IsADirectoryError)
FAILURES: tuple[type[BaseException], ...] = (RuntimeError, OSError)
_BOX = re.compile(r"[\u2500-\u257f]")  # rich's box-drawing characters
_ASCII_RULE = re.compile(r"-{5,}$")  # the same box without them: a title or nothing, then dashes


def parse(cls: type[T], argv: Sequence[str] | None, prog: str) -> T:
    """tyro's parse of `argv` into `cls`; a parse or validation error becomes one line on stderr and
    `SystemExit(2)` (tyro itself draws a multi-line box)."""
    # Imported here: spawned collection workers import the command's module and need no parser (tyro takes
    # ~70 ms to import).
    import tyro

    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            return tyro.cli(cls, args=list(sys.argv[1:] if argv is None else argv), prog=prog)
    except SystemExit as exc:
        if exc.code not in (0, None):
            # A config's own ValueError (raised while tyro builds it) names the field: tyro exits while
            # handling it. Otherwise tyro's message, drawn in a box, less an "Error parsing CONFIG: " prefix (one
            # naming a flag, "Error parsing --steps: ...", stays).
            error = exc.__context__
            while error is not None and not (isinstance(error, ValueError) and _from_post_init(error)):
                error = error.__context__
            message = (" ".join(str(error).split()) if error is not None else
                       re.sub(r"^Error parsing [\w.]+: ", "", _first_message(captured.getvalue())))
            print(f"{prog}: error: {message}", file=sys.stderr)
            raise SystemExit(EXIT_USAGE) from None
        sys.stderr.write(captured.getvalue())
        raise


def fail(prog: str, err: BaseException | str, code: int) -> int:
    """Print `err` as the command's one error line; returns `code`."""
    print(f"{prog}: error: {' '.join(str(err).split())}", file=sys.stderr)
    return code


def run_command(prog: str, cls: type[T], argv: Sequence[str] | None, body: Callable[[T], int | None], *,
                usage: tuple[type[BaseException], ...] = (),
                failures: tuple[type[BaseException], ...] = ()) -> int:
    """Parse `argv` into `cls`, then `body(cfg)`, which prints the results and returns an exit status (None:
    0); returns the exit status. A bad flag exits 2 (`--help` 0), exceptions of `usage` + `USAGE_ERRORS` 2,
    of `failures` + `FAILURES` 1, Ctrl-C 130, each with one line on stderr."""
    try:
        cfg = parse(cls, argv, prog)
    except SystemExit as stop:  # parse printed the line (or the help)
        return stop.code if isinstance(stop.code, int) else EXIT_OK
    try:
        return int(body(cfg) or EXIT_OK)
    except usage + USAGE_ERRORS as err:
        return fail(prog, err, EXIT_USAGE)
    except failures + FAILURES as err:
        return fail(prog, err, EXIT_FAILURE)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _from_post_init(error: BaseException) -> bool:
    """Whether a config's `__post_init__` raised `error` (not tyro's own conversion of a flag's text)."""
    tb = error.__traceback__
    while tb is not None:
        frame = tb.tb_frame
        if frame.f_code.co_name == "__post_init__" and not frame.f_globals.get("__name__", "").startswith("tyro"):
            return True
        tb = tb.tb_next
    return False


def _first_message(text: str) -> str:
    """The first paragraph of tyro's error box, as one line (the box is drawn in box-drawing characters on
    a terminal, in dashes elsewhere)."""
    lines, started = [], False
    for raw in text.splitlines():
        stripped = raw.strip()
        content = _ASCII_RULE.sub("", _BOX.sub("", stripped)).strip()
        if stripped.startswith("\u256d") or (not started and _ASCII_RULE.search(stripped)):  # the top edge, titled
            started = True
            continue
        if started and not content:
            if lines:
                break  # a divider or the bottom edge ends the first paragraph
            continue
        if started:
            lines.append(content)
    return " ".join(lines) or " ".join(text.split()) or "invalid arguments"
