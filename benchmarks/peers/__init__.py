"""Peer implementations and adapters used by the benchmarks (not part of the library)."""
