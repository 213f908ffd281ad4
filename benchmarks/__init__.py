"""Benchmarks: each ``bench_<module>.py`` measures one stage against its peer."""
