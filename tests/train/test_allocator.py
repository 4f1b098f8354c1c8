"""train/allocator.py sets glibc's thresholds where the C library is glibc (its effect on training steps is
a measurement, `linetracer-bench train --roofline`: page faults per step depend on the order of every other
allocation, too variable for a test)."""

import platform

import pytest

from train.allocator import keep_freed_memory


@pytest.mark.skipif(platform.system() != "Linux" or not platform.libc_ver()[0].startswith("glibc"),
                    reason="the thresholds are glibc's")
def test_glibc_takes_the_thresholds():
    assert keep_freed_memory() and keep_freed_memory()
