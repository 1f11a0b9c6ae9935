"""Part A, the self-learning paper's experiments: protocols, grids, the lookup table, reports, ``auto``."""
