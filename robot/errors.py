"""User-facing errors. ``cli.py`` prints them as one line and exits with status 2."""


class InputError(ValueError):
    """Bad user input: a missing or corrupt file, a wrong shape, an invalid argument.

    The message names the file or argument and says what is wrong, in one line.
    """
