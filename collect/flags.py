"""`RerunFlag`: the type of every command's `--rerun` flag (here, not in viz/, which imports only rerun and
numpy; collect/ is the lowest package every command with the flag imports) (linetracer-train, -run, -viz), parsed by
`viz.sink.parse_sink`. One flag, the spellings of `viz/sink.py`'s table, as separate words or one quoted
word: `--rerun file`, `--rerun file PATH`, `--rerun 'file PATH'`, `--rerun spawn`, `--rerun connect ADDR`,
`--rerun 'connect ADDR'`, `--rerun none`. The value is the words joined by spaces (a str)."""

from __future__ import annotations

from typing import Annotated

from tyro.constructors import PrimitiveConstructorSpec

from viz.sink import parse_sink


def _from_words(words: list[str]) -> str:
    text = " ".join(words)
    parse_sink(text)  # a bad sink is a parse error: one line, exit 2
    return text


RerunFlag = Annotated[str, PrimitiveConstructorSpec(
    nargs="+", metavar="{file [PATH],spawn,connect [ADDR],none}", instance_from_str=_from_words,
    is_instance=lambda value: isinstance(value, str), str_from_instance=lambda value: value.split())]
