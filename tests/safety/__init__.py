"""The safety-violation regression suite."""
