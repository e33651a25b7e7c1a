"""The one exception type for bad input: its message names the file or parameter and the fix."""


class MvpError(Exception):
    """Bad input (a file, a parameter, an observation): shown to the user as one line."""
