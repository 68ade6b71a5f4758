"""Exception types of the project.

Every error caused by user input subclasses :class:`LmpcError` (itself a
``ValueError``); the CLI prints its message on one line and exits with code 2.
Run-time failures (:class:`RunTimeFailure`) exit with code 1.
"""


class LmpcError(ValueError):
    """Bad input: a config, model, trajectory or artifact that cannot be used."""


class ConfigError(LmpcError):
    """A configuration file or value is malformed or inconsistent."""


class ArtifactError(LmpcError):
    """An HDF5 artifact is missing, truncated, foreign or mismatched."""


class InfeasibleError(LmpcError):
    """An optimization problem built from the input has no solution."""


class RunTimeFailure(RuntimeError):
    """A failure at run time that is not the user's input (exit code 1)."""
