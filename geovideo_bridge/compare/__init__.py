"""Codec comparison reports (`gvb compare`): every preset at every rate on one chart, against baselines."""

from .driver import QUICK, CompareOptions, compare

__all__ = ["QUICK", "CompareOptions", "compare"]
