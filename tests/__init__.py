"""The test suite: specifications of corridor_safe through its public API."""
