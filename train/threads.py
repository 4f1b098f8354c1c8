"""How many torch CPU threads a training or evaluation process uses when the user does not say.

On the 2-core machine this project is measured on, training at 2 threads fell to 0.10-0.15 of its rate
while one other CPU-bound process ran (torch's OpenMP threads wait on each other at every operation, and
one of them is always descheduled), while 1 thread kept its whole rate; alone, 1 thread was as fast as 2
(the model is small: an 8x12 frame, batch 16). So the automatic choice leaves half of the cores this
process may run on (`os.sched_getaffinity`) to the rest of the machine and shares them among the
`processes` that a command starts side by side: 1 thread on 2 cores, 4 on 16 cores with 2 processes.
`linetracer-bench train --busy` measures the rate beside a busy process.
"""

from __future__ import annotations

import os


def available_cores() -> int:
    """CPU cores this process may run on (its affinity mask, not the machine's core count)."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # platforms without sched_getaffinity
        return max(os.cpu_count() or 1, 1)


def resolve_threads(requested: int, processes: int = 1) -> int:
    """`requested` if >= 1; 0 means automatic: half of the available cores shared by `processes`, at least 1."""
    if requested < 0:
        raise ValueError(f"--threads must be >= 0 (0: automatic), got {requested}")
    if requested >= 1:
        return requested
    return max(available_cores() // (2 * max(processes, 1)), 1)
