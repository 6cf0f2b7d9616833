"""Sub-commands of the ``monoshot`` CLI, one module each (see worker/cli.py)."""


class UsageError(Exception):
    """A user's mistake on the command line (exit code 2)."""
