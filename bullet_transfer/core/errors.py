"""The error types the CLI maps to exit codes, importable without torch (so that a bad config
or path is reported in a fraction of a second, before the learner is loaded)."""


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt, unsafe or of another format. Message is for the user."""


class NonFiniteError(FloatingPointError):
    """Training produced NaN or inf; the message names the iteration and the quantity."""


class NonFiniteCheckpointError(NonFiniteError):
    """A checkpoint, embedding or estimator file holds NaN or inf weights: the training that
    wrote it diverged, or the file was altered. The CLI exits 3, as for a diverged training."""


class PluginError(ValueError):
    """A transfer or identification method (a plug-in or a built-in resolved by name) cannot be
    loaded, raised, or returned something of the wrong type. The message names it; exit 2."""


class PluginNonFiniteError(NonFiniteError):
    """A method returned a NaN or inf latent or correction. The message names it; exit 3."""


class WorkerFailure(RuntimeError):
    """A worker process of a run died under a stage again after the retry. One line; exit 1."""
