"""What the command line shows: verbosity, progress bars, and quiet third-party start-up.

* ``verbose()``: True when ``robotmdm --verbose`` (or ``ROBOTMDM_VERBOSE=1``) asked for the messages
  that are hidden by default (Warp's CUDA-driver warning on CPU machines, the sentence encoder's
  "Loading weights" bar). The flag travels in the environment, so worker processes see it too.
* ``progress(...)``: a tqdm bar on stderr when stderr is a terminal; otherwise (logs, pipes, CI) a
  plain line every ``log_every_s`` seconds and one at the end, so a log shows a long job moving
  without carriage-return noise.
* ``quiet_native_stderr()``: a context that sends file descriptor 2 to /dev/null (C libraries print
  there directly, out of reach of Python's ``sys.stderr``), unless verbose.

No imports of torch or warp here: the CLI parser uses this module.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Iterable, Iterator
from typing import Any

VERBOSE_ENV = "ROBOTMDM_VERBOSE"
"""Environment variable behind :func:`verbose` ("1": verbose)."""


def verbose() -> bool:
    """True when hidden start-up messages should be shown (``--verbose``)."""
    return os.environ.get(VERBOSE_ENV, "") not in ("", "0")


def set_verbose(on: bool) -> None:
    """Set :func:`verbose` for this process and the processes it starts."""
    os.environ[VERBOSE_ENV] = "1" if on else "0"


@contextlib.contextmanager
def quiet_native_stderr() -> Iterator[None]:
    """Discard what C code writes to file descriptor 2 inside the block (nothing when verbose)."""
    if verbose():
        yield
        return
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no real fd 2 (embedded interpreters, some test runners)
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


def _stderr_is_tty() -> bool:
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


class LogProgress:
    """The non-terminal stand-in for a tqdm bar: ``desc: k/total (p %), t s`` lines on stderr, at most
    one per ``log_every_s`` seconds, and a last one on ``close()``. Supports the tqdm calls we use:
    iteration, ``update``, ``set_postfix``, ``close`` and ``with``."""

    def __init__(
        self,
        iterable: Iterable | None = None,
        total: int | float | None = None,
        desc: str = "",
        unit: str = "it",
        log_every_s: float = 10.0,
        disable: bool = False,
        initial: int | float = 0,
    ):
        self.iterable = iterable
        if total is None and iterable is not None and hasattr(iterable, "__len__"):
            total = len(iterable)
        self.total, self.desc, self.unit, self.every = total, desc, unit, log_every_s
        self.disable = disable
        self.n = initial
        self.postfix = ""
        self.start = self.last = time.monotonic()
        self.closed = False
        self.logged: int | float | None = None

    def _line(self) -> str:
        t = time.monotonic() - self.start
        done = f"{self.n:g}/{self.total:g} {self.unit}" if self.total else f"{self.n:g} {self.unit}"
        pct = f" ({100.0 * self.n / self.total:.0f} %)" if self.total else ""
        post = f", {self.postfix}" if self.postfix else ""
        return f"{self.desc}: {done}{pct}, {t:.0f} s{post}"

    def _maybe_log(self, force: bool = False) -> None:
        now = time.monotonic()
        if self.disable or not (force or now - self.last >= self.every):
            return
        self.last, self.logged = now, self.n
        print(self._line(), file=sys.stderr, flush=True)

    def update(self, n: int | float = 1) -> None:
        self.n += n
        self._maybe_log()

    def set_postfix(self, ordered_dict: dict | None = None, refresh: bool = True, **kwargs: Any) -> None:
        items = {**(ordered_dict or {}), **kwargs}
        self.postfix = ", ".join(f"{k}={v}" for k, v in items.items())

    def set_description(self, desc: str | None = None, refresh: bool = True) -> None:
        self.desc = desc or ""

    def refresh(self) -> None:
        pass

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            if self.n and self.logged is not None and self.logged != self.n:  # a long job: its last count
                self._maybe_log(force=True)

    def __iter__(self):
        for item in self.iterable:
            yield item
            self.update(1)
        self.close()

    def __enter__(self) -> LogProgress:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def progress(
    iterable: Iterable | None = None,
    total: int | float | None = None,
    desc: str = "",
    unit: str = "it",
    disable: bool = False,
    log_every_s: float = 10.0,
    **tqdm_kwargs: Any,
):
    """A progress bar for a job of ``total`` units: tqdm on a terminal's stderr, else :class:`LogProgress`
    (periodic one-line reports). ``disable`` turns both off."""
    if _stderr_is_tty():
        from tqdm import tqdm

        return tqdm(iterable, total=total, desc=desc, unit=unit, disable=disable, file=sys.stderr, **tqdm_kwargs)
    initial = tqdm_kwargs.get("initial", 0)
    return LogProgress(iterable, total, desc, unit, log_every_s=log_every_s, disable=disable, initial=initial)
