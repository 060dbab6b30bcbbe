"""Navigation environments: the batched env the learner uses and its Gymnasium front-ends."""

import gymnasium as gym

ENV_ID = "BulletTransfer/Nav-v0"
TRANSFERRED_ID = "BulletTransfer/Transferred-v0"


def register_envs() -> None:
    if ENV_ID in gym.registry:
        return
    gym.register(
        id=ENV_ID,
        entry_point="bullet_transfer.envs.gym_env:NavEnv",
        vector_entry_point="bullet_transfer.envs.gym_env:NavVectorEnv",
        # No max_episode_steps: the env truncates itself at the task's episode length.
    )
    # A robot of a finished run, its correction applied: gym.make(TRANSFERRED_ID, run="reports/paper",
    # hardware="sensor4", task=1). A string entry point: the API (the top layer) loads only on make.
    gym.register(id=TRANSFERRED_ID, entry_point="bullet_transfer.api:transferred_env")
