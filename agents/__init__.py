"""Residual reinforcement-learning policies on top of the baselines (extra ``rl``)."""
