"""Running many jobs: the SQLite results store, local and Ray executors, the one grid loop, paired statistics.

Shared by both parts; knows nothing of either (a job is a function of a config dict).
"""
