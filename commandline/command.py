"""The shape of every `linetracer-*` command: parse (tyro) -> validate -> run -> at most one line on error.

Exit status, the same for all commands (README "Exit codes"):

| status | meaning |
|---|---|
| 0 | done |
| 1 | failed at run time: training diverged, a worker crashed, a disk filled (`RuntimeError`, `OSError`) |
| 2 | usage error: a bad flag, a missing or corrupt input file, an impossible value (`ValueError`, `FileNotFoundError`) |
| 130 | interrupted (Ctrl-C, 128 + SIGINT) |

Errors are one line on stderr, `PROG: error: ...`; an exception of any other kind is a bug and keeps its
traceback. A config is validated in one place, its `__post_init__` (a `ValueError` naming the field): tyro
reports it as a parse failure, and code that builds the config gets the same error.

The message of a parse failure comes from tyro's structured parse-error events (`tyro._errors`), not from
the box it draws: tyro marks that module private and experimental, which is why pyproject.toml pins tyro
to the release these tests ran on.
"""

from __future__ import annotations

import contextlib
import dataclasses
import shlex
import signal
import sys
import threading
import typing
from collections.abc import Callable, Sequence
from typing import TypeVar

T = TypeVar("T")

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
USAGE_ERRORS: tuple[type[BaseException], ...] = (ValueError, FileNotFoundError, NotADirectoryError, IsADirectoryError)
FAILURES: tuple[type[BaseException], ...] = (RuntimeError, OSError)


class _Rejected(Exception):
    """Raised from tyro's parse-error hook: the one-line message of why the arguments were rejected."""


def _flag(argument) -> str:
    """`--steps` (or a positional's name) of one of tyro's argument definitions."""
    return str(argument.display_name())


def _reject(event) -> None:
    """tyro's parse-error hook: turn the event into one sentence and take over from tyro's error box."""
    from tyro import _errors as errors

    if isinstance(event, errors.InstantiationFailure):  # a config's __post_init__, or a value of the wrong type
        message = " ".join(str(event.message).split())
        if event.argument is not None and not message.startswith(_flag(event.argument)):
            message = f"{_flag(event.argument)}: {message}"
    elif isinstance(event, errors.UnrecognizedArgs):
        message = f"unrecognized arguments: {' '.join(event.tokens)} (--help lists the flags)"
    elif isinstance(event, errors.MissingArgs):
        missing = ", ".join(_flag(a.arg) for a in event.missing_arguments)
        message = f"missing {missing} (--help lists the flags)"
    elif isinstance(event, errors.InvalidChoice):
        message = f"{_flag(event.argument)} must be one of {', '.join(event.choices)}, got {event.value!r}"
    elif isinstance(event, errors.BadValue):
        what = "takes no value" if event.offending_value is not None else "needs a value"
        message = f"{_flag(event.argument)} {what}"
    else:  # an event this tyro release added: name it rather than guess
        message = f"invalid arguments ({type(event).__name__})"
    raise _Rejected(message)


def parse(cls: type[T], argv: Sequence[str] | None, prog: str) -> T:
    """tyro's parse of `argv` into `cls`; a rejected argument list is one line on stderr and `SystemExit(2)`."""
    # Imported here: spawned collection workers import the command's module and need no parser (tyro takes
    # ~70 ms to import).
    import tyro
    from tyro import _errors as errors

    args = list(sys.argv[1:] if argv is None else argv)
    try:
        with errors.on_parse_error(_reject):
            return tyro.cli(cls, args=args, prog=prog)
    except _Rejected as rejected:
        print(f"{prog}: error: {rejected}", file=sys.stderr)
        raise SystemExit(EXIT_USAGE) from None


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


def command_line(prog: str, cfg, skip: Sequence[str] = ()) -> str:
    """The command that `parse` turns back into `cfg` (a dataclass of the convention): `prog`, the positional
    fields, then a flag for every other field that differs from its default, in field order, quoted for a
    shell. `skip`: fields left out (how a call ran rather than what it computes, e.g. progress bars)."""
    return shlex.join([prog, *_arguments(cfg, "", skip)])


def _arguments(cfg, prefix: str, skip: Sequence[str] = ()) -> list[str]:
    """The words of `cfg`'s positional fields and non-default flags; a nested config's flags are
    `--PREFIX.FIELD`, as tyro names them."""
    import tyro

    hints = typing.get_type_hints(type(cfg), include_extras=True)
    positional, flags = [], []
    for field in dataclasses.fields(cfg):
        if field.name in skip:
            continue
        value, hint = getattr(cfg, field.name), hints[field.name]
        markers = getattr(hint, "__metadata__", ())
        if any(marker is tyro.conf.Positional for marker in markers):
            positional += _words(value, markers)
            continue
        default = (field.default if field.default is not dataclasses.MISSING else
                   field.default_factory() if field.default_factory is not dataclasses.MISSING else dataclasses.MISSING)
        if value == default:
            continue
        flag = f"--{prefix}{field.name.replace('_', '-')}"
        if dataclasses.is_dataclass(value):
            flags += _arguments(value, f"{prefix}{field.name.replace('_', '-')}.")
        elif isinstance(value, bool):
            flags.append(flag if value else f"--{prefix}no-{field.name.replace('_', '-')}")
        else:
            flags += [flag, *_words(value, markers)]
    return positional + flags


def _words(value, markers: tuple) -> list[str]:
    """A field's value as the words of its flag: a tuple's items, a path as text, a `RerunFlag` its words."""
    from commandline.flags import RERUN_SPEC

    if isinstance(value, (tuple, list)):
        return [str(item) for item in value]
    if RERUN_SPEC in markers:
        return str(value).split()
    return [str(value)]


@contextlib.contextmanager
def interrupts_held():
    """Ctrl-C held back until the block is done, then raised: for work that an interrupt must not cut in
    two (a dataset's commit, whose writes go on in other threads after the main thread is interrupted; an
    object whose constructor an interrupt would leave half made). Outside the main thread, or under a SIGINT
    handler of the caller's own, the block runs as it is."""
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        yield
        return
    held = []
    signal.signal(signal.SIGINT, lambda signum, frame: held.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if held:
        raise KeyboardInterrupt
