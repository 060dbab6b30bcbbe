"""The embedding learner: networks, rollouts, PPO pretraining, transfer and checkpoints."""
