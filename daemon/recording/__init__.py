"""Recordings and the live view share one channel naming table (``channels``): MCAP and CSV out,
either read back, and ``hydrotrack plot``."""
