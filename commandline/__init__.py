"""The command convention every `linetracer-*` command's `main(argv)` follows, in one leaf package (tyro and
the standard library only; every package may import it, it imports no other project package):

| module | what |
|---|---|
| `command` | parse (tyro) -> validate (the config's `__post_init__`) -> run -> at most one line on error; the exit codes; `command_line`, the command that rebuilds a config; `interrupts_held`, Ctrl-C held back over work it must not cut |
| `flags` | the flag types shared by several commands (`RerunFlag`) |

    def main(argv=None) -> int:
        return run_command(PROG, SimCommand, argv, _run)   # _run(cfg) prints its results
"""

from commandline.command import (EXIT_FAILURE, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, FAILURES, USAGE_ERRORS,
                                 command_line, fail, interrupts_held, parse, run_command)
from commandline.flags import SINK_KINDS, RerunFlag, rerun_words, viewer_url

__all__ = ["EXIT_FAILURE", "EXIT_INTERRUPTED", "EXIT_OK", "EXIT_USAGE", "FAILURES", "SINK_KINDS", "USAGE_ERRORS",
           "RerunFlag", "command_line", "fail", "interrupts_held", "parse", "rerun_words", "run_command", "viewer_url"]
