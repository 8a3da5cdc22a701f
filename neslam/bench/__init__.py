"""Benchmark suite: methods x datasets -> results.md / results.json / plots."""

from neslam.bench.config import BenchConfig, load_bench_config, parse_config
from neslam.bench.report import write_report
from neslam.bench.suite import run_suite

__all__ = ["BenchConfig", "load_bench_config", "parse_config", "run_suite", "write_report"]
