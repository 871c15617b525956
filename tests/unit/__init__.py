"""Unit tier: in-process, no bridge, no subprocess."""
