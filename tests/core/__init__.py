"""The C shield core checked on golden vectors (make_golden.py, golden_test.c)."""
