"""Joint estimation of aircraft flight state and instrument errors (Shi Zhongke's method)."""

__version__ = "0.1.0"
