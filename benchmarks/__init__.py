"""Benchmarks: the evaluation package (benchmarks.evaluation) and the maintained scripts."""
