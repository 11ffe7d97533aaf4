"""Atomic writes: a reader sees the old file (or folder) or the new one, never a torn one.

Every writer of the package goes through these helpers. A file is written to a
temporary name in the same folder, flushed, ``fsync``-ed and moved over the target
with :func:`os.replace` (atomic on POSIX and Windows); several files that belong
together (weights and their config) are written aside first and then replaced one by
one, the earlier ones put back if a later one fails. A folder is built under a
temporary name and renamed into place the same way. An ``OSError`` on the way (a full
disk, a read-only folder) is raised with the target file's name and the previous
version is left as it was; so is the OS error a serializer reports in its own type
(safetensors' ``SafetensorError: ... (os error 28)``). ``torch.save`` to a path reports
a full disk as an unrelated ``RuntimeError``: the package's torch files are serialised
in memory and written with :func:`atomic_write_bytes` instead.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = [
    "atomic_dir",
    "atomic_file",
    "atomic_files",
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
    "read_json",
    "writing",
]


# Rust's std::io::Error as safetensors' messages carry it: "... (os error 28)".
_RUST_OS_ERROR = re.compile(r"\(os error (\d+)\)")


def _os_error(err: BaseException) -> OSError | None:
    """The operating system's error behind ``err`` (a write that failed), else ``None``.

    ``err`` itself when it is an ``OSError``; for a serializer's own exception type
    that reports the failed write as ``(os error N)`` in its message (safetensors
    does), ``OSError(N)`` rebuilt from it.

    Examples:
        >>> _os_error(RuntimeError("I/O error: No space left on device (os error 28)")).errno
        28
        >>> _os_error(ValueError("not a write error")) is None
        True
    """
    if isinstance(err, OSError):
        return err
    match = _RUST_OS_ERROR.search(str(err)) if isinstance(err, Exception) else None
    if match is None:
        return None
    code = int(match.group(1))
    return OSError(code, os.strerror(code))


def _named(err: OSError, target: Path | str, tmp: Path | str | None = None) -> OSError:
    """``err`` again, naming ``target`` (not the temporary file) and what was kept."""
    name = err.filename
    if name is not None and tmp is not None and str(name) != str(tmp):
        return err  # about another file (e.g. a parent folder): its own name says it
    reason = err.strerror or str(err) or type(err).__name__
    new = OSError(err.errno, f"{reason} (writing {Path(target).name}; the previous version is "
                  "kept)", str(target))  # fmt: skip
    return new if err.errno is not None else type(err)(f"{target}: {reason}")


def _mktemp(path: Path) -> Path:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:  # the mode a plain open() would give (mkstemp makes 0600 files)
        os.chmod(tmp, path.stat().st_mode & 0o777 if path.exists() else 0o644)
    except OSError:
        pass
    return Path(tmp)


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _commit(pairs: list[tuple[Path, Path]]) -> None:
    """Move each temporary file over its target; a failure puts the earlier ones back."""
    replaced: list[tuple[Path, Path | None]] = []
    backups: list[Path] = []
    try:
        for tmp, target in pairs:
            backup = None
            if len(pairs) > 1 and target.exists():  # kept until all are replaced
                backup = target.with_name(f".{target.name}.old.{os.getpid()}")
                backup.unlink(missing_ok=True)
                backups.append(backup)
                try:
                    os.link(target, backup)
                except OSError:
                    shutil.copy2(target, backup)
            try:
                os.replace(tmp, target)
            except OSError as err:
                raise _named(err, target, tmp) from err
            replaced.append((target, backup))
    except BaseException:
        for target, backup in reversed(replaced):
            if backup is not None:
                os.replace(backup, target)
            else:
                target.unlink(missing_ok=True)
        raise
    finally:
        for backup in backups:
            backup.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_files(*paths: str | Path) -> Iterator[list[Path]]:
    """Write several files all-or-nothing: yields one temporary path per target.

    The caller writes each temporary file; on leaving the block they are ``fsync``-ed
    and replace their targets. If the block raises (or a replace fails) the temporary
    files are removed and every target keeps its previous contents.

    Raises:
        OSError: a write or a replace failed (a full disk, a read-only folder); the
            message names the target file.

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> d = Path(tempfile.mkdtemp())
        >>> with atomic_files(d / "a.txt", d / "b.txt") as (a, b):
        ...     _ = a.write_text("1"), b.write_text("2")
        >>> sorted(p.name for p in d.iterdir()), (d / "b.txt").read_text()
        (['a.txt', 'b.txt'], '2')
    """
    targets = [Path(p) for p in paths]
    for t in targets:
        t.parent.mkdir(parents=True, exist_ok=True)
    tmps: list[Path] = []
    current: Path | None = None
    try:
        for t in targets:
            tmps.append(_mktemp(t))
        yield list(tmps)
        for tmp, t in zip(tmps, targets):
            current = t
            _fsync(tmp)
        current = None
        _commit(list(zip(tmps, targets)))
    except BaseException as err:
        for tmp in tmps:
            tmp.unlink(missing_ok=True)
        os_err = _os_error(err)
        if os_err is not None:
            failed = current or _which(os_err, tmps, targets)
            raise _named(os_err, failed, dict(zip(targets, tmps)).get(failed)) from err
        raise


def _which(err: OSError, tmps: list[Path], targets: list[Path]) -> Path:
    for tmp, t in zip(tmps, targets):
        if err.filename is not None and str(err.filename) in (str(tmp), str(t)):
            return t
    return targets[0] if len(targets) == 1 else targets[0].parent


@contextlib.contextmanager
def writing(path: str | Path) -> Iterator[None]:
    """Re-raise an ``OSError`` of the block (e.g. a full disk) naming ``path``.

    A serializer's exception that reports a failed write (``(os error N)``, as
    safetensors does) is raised as that ``OSError`` too.

    Examples:
        >>> import errno
        >>> with writing("m/model.safetensors"):
        ...     raise OSError(errno.ENOSPC, "No space left on device")
        Traceback (most recent call last):
        ...
        OSError: [Errno 28] No space left on device (writing model.safetensors; ...
    """
    try:
        yield
    except Exception as err:
        os_err = _os_error(err)
        if os_err is None:
            raise
        raise _named(os_err, path) from err


@contextlib.contextmanager
def atomic_file(path: str | Path) -> Iterator[Path]:
    """Write one file atomically: yields the temporary path to write (see :func:`atomic_files`).

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> p = Path(tempfile.mkdtemp()) / "w.bin"
        >>> with atomic_file(p) as tmp:
        ...     _ = tmp.write_bytes(b"xyz")
        >>> p.read_bytes()
        b'xyz'
    """
    with atomic_files(path) as (tmp,):
        yield tmp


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
    try:
        text = json.dumps(data, indent=indent, default=default)
    except (TypeError, ValueError) as err:
        raise type(err)(f"{path}: the data is not JSON data ({err}); nothing written") from err
    return atomic_write_text(path, text)


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (temporary file, fsync, ``os.replace``).

    Raises:
        OSError: the write failed (e.g. a full disk); names ``path``, which is unchanged.

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> p = atomic_write_text(Path(tempfile.mkdtemp()) / "card.md", "# card")
        >>> p.read_text()
        '# card'
    """
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_bytes(path: str | Path, data: bytes | bytearray | memoryview) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file, fsync, ``os.replace``).

    For files a serializer builds in memory first, e.g. ``torch.save`` into an
    ``io.BytesIO``: written here, a full disk raises ``OSError(ENOSPC)`` naming ``path``
    (``torch.save`` to a path raises an unrelated ``RuntimeError`` instead).

    Raises:
        OSError: the write failed (e.g. a full disk); names ``path``, which is unchanged.

    Examples:
        >>> import io, tempfile, torch
        >>> from pathlib import Path
        >>> buf = io.BytesIO()
        >>> torch.save({"step": torch.tensor(3)}, buf)
        >>> p = atomic_write_bytes(Path(tempfile.mkdtemp()) / "state.pt", buf.getbuffer())
        >>> int(torch.load(p, weights_only=True)["step"])
        3
    """
    path = Path(path)
    data = memoryview(data).cast("B")
    with atomic_file(path) as tmp:
        fd = os.open(tmp, os.O_WRONLY | os.O_TRUNC)
        try:
            while data:
                data = data[os.write(fd, data) :]
        finally:
            os.close(fd)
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
    except BaseException as err:
        shutil.rmtree(tmp, ignore_errors=True)
        os_err = _os_error(err)
        if os_err is not None and (os_err.filename is None or str(tmp) in str(os_err.filename)):
            raise _named(os_err, path) from err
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
