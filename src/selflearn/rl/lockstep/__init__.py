"""Lockstep training: K agents of one method and network shape trained together (``group.train_group``)."""
