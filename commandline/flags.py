"""Flag types that several commands share, so that they parse alike.

`RerunFlag`, every `--rerun` flag (linetracer-train, -run, -viz): where the Rerun recording goes, in the
spellings of this table, as separate words or one quoted word (`--rerun file PATH` or `--rerun 'file PATH'`).
The value is the words joined by spaces (a str); `viz.sink.parse_sink` opens the sink it names.

| spec | effect |
|---|---|
| `file` | write the command's default path (e.g. RUN_DIR/train.rrd) |
| `file PATH` | write PATH instead |
| `spawn` | start a viewer on port 9876 (or reuse one there) and stream to it |
| `connect` / `connect ADDR` | stream to a running viewer; ADDR is `rerun+http://HOST:PORT/proxy` or `HOST:PORT` |
| `none` | log nothing |
"""

from __future__ import annotations

import re
from typing import Annotated

from tyro.constructors import PrimitiveConstructorSpec

SINK_KINDS = ("file", "spawn", "connect", "none")


def rerun_words(text: str) -> tuple[str, str | None]:
    """(kind, target) of a `--rerun` value: `file [PATH]`, `spawn`, `connect [ADDR]` or `none`, the connect
    address as a Rerun gRPC URL; a one-line ValueError otherwise."""
    words = str(text).split()
    text = " ".join(words)
    if not words or words[0] not in SINK_KINDS:
        raise ValueError(f"--rerun must be one of: file [PATH], spawn, connect [ADDR], none; got {text!r}")
    kind, rest = words[0], words[1:]
    if kind in ("spawn", "none"):
        if rest:
            raise ValueError(f"--rerun {kind} takes no argument, got {text!r}")
        return kind, None
    if len(rest) > 1:
        raise ValueError(f"--rerun {kind} takes at most one argument, got {text!r}")
    if kind == "connect" and rest:
        return kind, viewer_url(rest[0])
    return kind, rest[0] if rest else None


def viewer_url(address: str) -> str:
    """A Rerun 0.41 gRPC URL (`rerun+http://HOST:PORT/proxy`) from itself or from `HOST:PORT`."""
    if re.fullmatch(r"rerun(\+https?)?://[^/\s]+/proxy", address):
        return address
    if re.fullmatch(r"[\w.\-]+:\d{1,5}", address):
        return f"rerun+http://{address}/proxy"
    raise ValueError(
        f"--rerun connect needs rerun+http://HOST:PORT/proxy (or rerun://, rerun+https://) or HOST:PORT, "
        f"got {address!r}"
    )


def _from_words(words: list[str]) -> str:
    text = " ".join(words)
    rerun_words(text)  # a bad sink is a parse error: one line, exit 2
    return text


RERUN_SPEC = PrimitiveConstructorSpec(
    nargs="+", metavar="{file [PATH],spawn,connect [ADDR],none}", instance_from_str=_from_words,
    is_instance=lambda value: isinstance(value, str), str_from_instance=lambda value: value.split())
RerunFlag = Annotated[str, RERUN_SPEC]
