"""Atomic file writes: write to a temporary file in the same folder, fsync, then rename.

A job killed at any point leaves either the old file or the new one, never a truncated one. The
temporary file is named ``.<name>.<pid>.<random>.tmp[<suffix>]``: a later write of the same file
removes the ones whose process is gone (a killed job's leftovers), never a live writer's. Written
files get the permissions of a plain ``open()`` (0666 less the umask: 0644 under umask 022), not
``mkstemp``'s 0600.

Also here: :func:`check_writable` (an output path a command can write, checked before its work
starts) and :func:`user_cache_dir` (where caches go: never into the installed package).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

CACHE_ENV = "ROBOTMDM_CACHE"
"""Environment variable that overrides :func:`user_cache_dir`."""


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def remove_stale_temps(path: str | Path) -> list[Path]:
    """Delete the temporary files that killed writes of ``path`` left beside it (their process is gone)."""
    path = Path(path)
    removed = []
    try:
        candidates = list(path.parent.glob(f".{path.name}.*.tmp*"))
    except OSError:
        return removed
    for cand in candidates:
        parts = cand.name[len(path.name) + 2 :].split(".")
        if not parts or not parts[0].isdigit():
            continue
        if int(parts[0]) != os.getpid() and not _pid_alive(int(parts[0])):
            try:
                cand.unlink()
                removed.append(cand)
            except OSError:
                pass
    return removed


def temp_path(path: str | Path, keep_suffix: bool = False) -> Path:
    """A fresh temporary name beside ``path`` (``.<name>.<pid>.<random>.tmp``, plus ``path``'s suffix when
    ``keep_suffix``: encoders that pick the container from the extension); stale ones are removed first."""
    path = Path(path)
    remove_stale_temps(path)
    return path.with_name(
        f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp" + (path.suffix if keep_suffix else "")
    )


def atomic_write(path: str | Path, write: Callable[[io.BufferedWriter], None]) -> Path:
    """Call ``write(f)`` on a temporary file beside ``path``, then rename it onto ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the umask applies, as for open()
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    return atomic_write(path, lambda f: f.write(data))


def atomic_write_json(path: str | Path, obj: Any) -> Path:
    text = json.dumps(obj, indent=2, sort_keys=True, default=json_default) + "\n"
    return atomic_write_bytes(path, text.encode())


def write_benchmark_json(path: str | Path, benchmark: str, fields: dict[str, Any]) -> Path:
    """A benchmark script's result: {'benchmark': ``benchmark`` (its path, e.g. 'bench/fid_floor.py'), 'command': the
    command line, 'hardware': the processor, then ``fields``} written atomically to ``path``; prints 'wrote <path>'."""
    import platform
    import sys

    doc = {
        "benchmark": benchmark,
        "command": " ".join(sys.argv),
        "hardware": platform.processor() or platform.machine(),
        **fields,
    }
    out = atomic_write_json(path, doc)
    print(f"wrote {path}")
    return out


def atomic_save_npz(path: str | Path, **arrays: Any) -> Path:
    """``np.savez_compressed`` through :func:`atomic_write` (the name is kept exactly)."""
    import numpy as np

    return atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def json_default(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def check_writable(path: str | Path | None, flag: str, folder: bool = False) -> Path | None:
    """Raise one InputError line (naming ``flag``) unless ``path`` can be written: its nearest existing
    folder must accept a new file (tried with a temporary file, removed at once), and an existing
    ``path`` must be a file (a folder when ``folder``) that we may replace. Creates nothing.
    For a command to call before its work starts; None passes (no output asked for)."""
    from robotmdm.robot.errors import InputError

    if path is None:
        return None
    p = Path(path)
    if str(path) == "":
        raise InputError(f"{flag}: empty path")
    if p.exists():
        if folder and not p.is_dir():
            raise InputError(f"{flag} {p}: exists and is not a folder")
        if not folder and p.is_dir():
            raise InputError(f"{flag} {p}: is a folder, expected a file name")
    probe_dir = p if (folder and p.is_dir()) else p.parent
    while not probe_dir.exists():
        if probe_dir.parent == probe_dir:
            break
        probe_dir = probe_dir.parent
    if not probe_dir.is_dir():
        raise InputError(f"{flag} {p}: {probe_dir} is not a folder")
    try:
        fd, probe = tempfile.mkstemp(dir=probe_dir, prefix=".robotmdm-write-check.")
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise InputError(f"{flag} {p}: cannot write in {probe_dir} ({err.strerror or type(err).__name__})") from None
    return p


def user_cache_dir() -> Path:
    """The per-user cache folder: ``$ROBOTMDM_CACHE``, else ``$XDG_CACHE_HOME/robotmdm``, else
    ``~/.cache/robotmdm`` (not created here)."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "robotmdm"
