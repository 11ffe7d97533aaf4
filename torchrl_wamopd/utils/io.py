"""Atomic writes: a reader sees the old file (or folder) or the new one, never a torn one.

A JSON file is written to a temporary file in the same folder, flushed, ``fsync``-ed
and moved over the target with :func:`os.replace` (atomic on POSIX and Windows). A
folder is built under a temporary name and renamed into place the same way.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = ["atomic_dir", "atomic_write_json", "atomic_write_text", "read_json"]


def atomic_write_json(
    path: str | Path, data: Any, *, indent: int | None = 2, default: Any = None
) -> Path:
    """Write ``data`` as JSON to ``path`` atomically (temporary file + ``os.replace``).

    The data is serialised before anything is written, so an object JSON cannot hold
    raises ``TypeError`` and leaves ``path`` as it was.

    Args:
        path: target file; its parent folders are created.
        data: a JSON-able object.

    Keyword Args:
        indent: ``json.dumps`` indentation.
        default: ``json.dumps``'s fallback for objects JSON cannot hold (e.g. ``str``).

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> p = Path(tempfile.mkdtemp()) / "state.json"
        >>> _ = atomic_write_json(p, {"iteration": 3})
        >>> read_json(p)
        {'iteration': 3}
        >>> sorted(f.name for f in p.parent.iterdir())  # no temporary file left behind
        ['state.json']
    """
    return atomic_write_text(path, json.dumps(data, indent=indent, default=default))


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (temporary file, fsync, ``os.replace``).

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> p = atomic_write_text(Path(tempfile.mkdtemp()) / "card.md", "# card")
        >>> p.read_text()
        '# card'
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def read_json(path: str | Path, *, what: str = "JSON file") -> Any:
    """Read a JSON file; a missing or torn file raises an error that names it.

    Args:
        path: the file.

    Keyword Args:
        what: what the file is, for the message (e.g. ``"checkpoint state"``).

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: the file is not valid JSON (e.g. torn by a crash).

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> p = Path(tempfile.mkdtemp()) / "state.json"
        >>> _ = p.write_text('{"iteration": ')
        >>> read_json(p, what="checkpoint state")
        Traceback (most recent call last):
        ...
        ValueError: checkpoint state .../state.json is torn or not valid JSON: ...
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} {path}: no such file")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{what} {path} is torn or not valid JSON: {err}") from err


@contextlib.contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """Build a folder under a temporary name and rename it to ``path`` on success.

    Yields the temporary folder (a sibling of ``path``). On an exception it is removed
    and ``path`` is untouched; on success an existing ``path`` is replaced (moved aside,
    the new folder renamed in, the old one deleted).

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> root = Path(tempfile.mkdtemp())
        >>> with atomic_dir(root / "iter_001") as d:
        ...     _ = (d / "a.txt").write_text("x")
        >>> sorted(p.name for p in root.iterdir()), (root / "iter_001" / "a.txt").read_text()
        (['iter_001'], 'x')
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    if path.exists():
        old = path.with_name(f".{path.name}.old.{os.getpid()}")
        if old.exists():
            shutil.rmtree(old)
        os.replace(path, old)
    try:
        os.replace(tmp, path)
    except BaseException:
        if old is not None and not path.exists():
            os.replace(old, path)
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
