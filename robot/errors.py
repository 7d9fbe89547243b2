"""User-facing errors. ``cli.py`` prints them as one line and exits with status 2."""

import sys
from collections.abc import Callable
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


def name_value_pairs(items: list[str], flag: str, form: str = "NAME=VALUE") -> dict[str, str]:
    """``["A=x", "B=y"]`` -> ``{"A": "x", "B": "y"}`` (in order); one clear error naming ``flag`` and ``form`` for
    an item without a name, an '=' or a value, or a name given twice."""
    out: dict[str, str] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name or not value:
            raise InputError(f"{flag} {item!r}: expected {form}")
        if name in out:
            raise InputError(f"{flag} {item!r}: the name {name!r} is given twice")
        out[name] = value
    return out


def run_reporting_user_errors(fn: Callable[[], int | None], prog: str) -> int:
    """Run ``fn`` (a command's or a script's main) and return its exit status.

    A user error is one line on stderr, ``<prog>: error: <message>``, and status 2: an InputError, or an
    OSError about a file (its name and the reason). Ctrl-C is ``<prog>: interrupted`` and status 130.
    Anything else is a bug and keeps its traceback.
    """
    try:
        return int(fn() or 0)
    except InputError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        if err.filename is None:  # not about a file the user named: a real failure, keep the traceback
            raise
        print(f"{prog}: error: {err.filename}: {err.strerror or type(err).__name__}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
