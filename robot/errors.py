"""User-facing errors. ``cli.py`` prints them as one line and exits with status 2."""

from pathlib import Path


class InputError(ValueError):
    """Bad user input: a missing or corrupt file, a wrong shape, an invalid argument.

    The message names the file or argument and says what is wrong, in one line.
    """


def require_file(path: str | Path | None, flag: str, what: str, hint: str = "") -> Path:
    """``path`` as a Path if it is a file, else an InputError naming the flag and the file."""
    if path is None:
        raise InputError(f"{flag}: {what} not given")
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{flag} {p}: {what} not found" + (f" ({hint})" if hint else ""))
    return p
