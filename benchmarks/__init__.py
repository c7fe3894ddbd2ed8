"""Benchmarks of the tool against its plain-IPOPT baseline (``make bench``); not installed."""
