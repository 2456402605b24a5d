"""Speed and sample-efficiency benchmarks. Run from the repository root, as modules where they
import the tests' references (``python -m benchmarks.bench_envs``,
``python -m benchmarks.bench_highway_junction``)."""
