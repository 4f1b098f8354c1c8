"""Benchmarks: long measurements that print ratios against a baseline measured in the same run."""
