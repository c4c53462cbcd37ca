"""Kept for benchmarks/identifiability.py, which puts tests/ on sys.path and imports this module:
the reference systems now live in tests/helpers/reference_systems.py, which the tests import."""

from helpers.reference_systems import PAIR_COUPLING, Part, dataset, pair_field, simulate, sine_forces, write_h5

__all__ = ["PAIR_COUPLING", "Part", "dataset", "pair_field", "sine_forces", "simulate", "write_h5"]
