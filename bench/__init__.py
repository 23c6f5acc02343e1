"""Benchmarks: ``python -m bench [NAME ...]`` runs them and writes ``bench/results/NAME.json``."""
