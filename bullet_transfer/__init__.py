"""bullet-transfer: transfer robot skills across hardware through task and hardware embeddings.

Importing the package registers the Gymnasium env ``BulletTransfer/Nav-v0``.
"""

from bullet_transfer.envs import register_envs

__version__ = "0.1.0"

register_envs()
