"""Baselines run by the same code on the same envs and budgets as the method: the model
variants and fine-tune-everything (variants.py), and SB3 PPO from scratch (sb3.py, optional)."""
