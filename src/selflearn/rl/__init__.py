"""Part A: learning from scratch with combinations of Q-learning method, replay memory and exploration."""
