"""Errors that reach the user as one line and exit code 2."""


class InputError(ValueError):
    """Bad input: the message names the problem and the fix, on one line."""
