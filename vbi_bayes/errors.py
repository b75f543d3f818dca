"""Exception types: every error a user can cause derives from `VBIError`.

The CLI turns such an error into one line on stderr and a non-zero exit code.
"""


class VBIError(Exception):
    """Base class of all user-facing errors of vbi_bayes."""


class ConfigError(VBIError, ValueError):
    """A model file or an override is invalid (names the section and key)."""


class DataError(VBIError, ValueError):
    """A dataset or data file is unreadable, incomplete or holds invalid values."""


class ConvergenceError(VBIError, RuntimeError):
    """An iteration (coupling, optimiser) did not converge."""


class OutputError(VBIError, OSError):
    """An output path cannot be written.

    A missing folder, no permission, a folder in the way, or files that writing it would
    destroy.
    """
