"""Benchmarks: each module measures and prints figures (medians, ratios); none asserts.
``make bench`` runs them all (``bench.run_all``)."""
