"""The command convention of `robot.command` (parse -> validate -> run -> one-line error, one set of exit
codes), for the packages above collect: train may import collect but not robot (shared/STYLE.md)."""

from robot.command import (EXIT_FAILURE, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, fail, parse,
                           run_command)

__all__ = ["EXIT_FAILURE", "EXIT_INTERRUPTED", "EXIT_OK", "EXIT_USAGE", "fail", "parse", "run_command"]
