"""Safe output files: never overwrite without ``force``, never leave a half-written file.

Every file the workbench writes (stand data, plots, reports, CLI outputs) goes through this
module. A file is first written to a temporary file in the target's directory, flushed and
fsync'ed, and only then renamed onto the target, so a crash, a full disk or Ctrl-C leaves
either the complete new file or no change at all; the temporary file is removed on any
exception, ``KeyboardInterrupt`` included. An existing target is refused unless ``force`` is
given (:class:`OutputExistsError`, a :class:`FileExistsError`); a missing or unwritable
directory raises :class:`OutputPathError` (an :class:`OSError`). Both carry one-line messages
meant to be shown to a CLI user as they are.

>>> import tempfile, pathlib
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> atomic_write(d / "a.txt", "hello\\n").read_text()
'hello\\n'
>>> try:
...     atomic_write(d / "a.txt", "again\\n")
... except FileExistsError as exc:
...     print(str(exc).replace(str(d), "DIR"))
DIR/a.txt exists; pass --force to overwrite
>>> with atomic_output(d / "b.txt", force=True) as f:
...     _ = f.write("line 1\\n")
>>> [p.name for p in atomic_write_group({d / "c.csv": "t_s\\n", d / "c.png": b"PNG"})]
['c.csv', 'c.png']
>>> sorted(p.name for p in d.iterdir())                       # no temporary files left
['a.txt', 'b.txt', 'c.csv', 'c.png']
"""

from __future__ import annotations

import errno
import os
import re
import tempfile
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any, Union

from .errors import TlwError
__all__ = [
    "OutputPathError", "OutputExistsError", "check_output_path", "atomic_write", "atomic_output",
    "atomic_write_group", "ensure_directory", "remove_stale_temporaries", "temporary_name_pid",
]

#: What :func:`atomic_write` accepts as content: bytes, text, a callable that writes to the
#: open file object, or ``(callable, mode)`` to choose the callable's file mode.
Content = Union[bytes, bytearray, memoryview, str, Callable[[IO[Any]], Any],
                tuple[Callable[[IO[Any]], Any], str]]

_MODES = ("w", "wb")


class OutputPathError(TlwError, OSError):
    """An output file cannot be written (missing or unwritable directory, full disk, ...)."""


class OutputExistsError(OutputPathError, FileExistsError):
    """The output file exists and ``force`` was not given."""


def _exists_message(path: Path) -> str:
    return f"{path} exists; pass --force to overwrite"


def check_output_path(path: str | os.PathLike[str], *, force: bool = False) -> Path:
    """Check, before any work is done, that `path` may be written.

    Parameters
    ----------
    path : str or path-like
        The output file.
    force : bool, optional
        Allow replacing an existing file (default False).

    Returns
    -------
    Path
        `path` as a :class:`~pathlib.Path`.

    Raises
    ------
    OutputExistsError
        The file exists and `force` is False.
    OutputPathError
        `path` is a directory, or its directory is missing, not a directory or not writable.
    """
    target = Path(os.fspath(path))
    if target.is_dir() or target.name in ("", ".", ".."):
        raise OutputPathError(f"cannot write {target}: it is a directory")
    if (target.exists() or target.is_symlink()) and not force:
        raise OutputExistsError(_exists_message(target))
    parent = target.parent
    if not parent.exists():
        raise OutputPathError(f"cannot write {target}: directory {parent} does not exist")
    if not parent.is_dir():
        raise OutputPathError(f"cannot write {target}: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputPathError(f"cannot write {target}: directory {parent} is not writable")
    return target


def _umask() -> int:
    """The process umask, read without changing it where the system allows."""
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _describe_os_error(target: Path, exc: OSError) -> str:
    parent = target.parent
    if isinstance(exc, FileNotFoundError):
        if parent.is_dir():
            return f"cannot write {target}: directory {parent} does not accept new files"
        return f"cannot write {target}: directory {parent} does not exist"
    if isinstance(exc, NotADirectoryError):
        return f"cannot write {target}: {parent} is not a directory"
    if isinstance(exc, PermissionError):
        return f"cannot write {target}: permission denied in directory {parent}"
    if isinstance(exc, IsADirectoryError):
        return f"cannot write {target}: it is a directory"
    reason = exc.strerror or str(exc) or type(exc).__name__
    return f"cannot write {target}: {reason}"


# Temporary files are ``.{target name}.tlw{pid}.{random}.tmp``: the pid tells a later run
# whether the writer is still alive (a crashed or killed run's files are stale).
_TMP_TAG = "tlw"
_TMP_NAME = re.compile(r"^\..+\." + _TMP_TAG + r"(\d+)\.[^.]+\.tmp$")


def temporary_name_pid(name: str) -> int | None:
    """The writer's process id in a temporary file name of this module, None for other names."""
    match = _TMP_NAME.match(name)
    return int(match.group(1)) if match else None


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:                 # exists, owned by someone else
        return True
    return True


def remove_stale_temporaries(directory: str | os.PathLike[str], *,
                             include_alive: frozenset[int] = frozenset()) -> list[Path]:
    """Remove the temporary files a crashed or killed writer left in `directory`.

    A temporary file is stale when the process that created it no longer runs, or its pid
    is in `include_alive` (worker processes this process has just stopped). Other files are
    never touched. Returns the removed files; a missing directory is no error.
    """
    removed = []
    try:
        entries = list(os.scandir(directory))
    except OSError:
        return removed
    for entry in entries:
        pid = temporary_name_pid(entry.name)
        if pid is None or not entry.is_file(follow_symlinks=False):
            continue
        if pid in include_alive or not _alive(pid):
            try:
                os.unlink(entry.path)
                removed.append(Path(entry.path))
            except OSError:
                pass
    return removed


def ensure_directory(path: str | os.PathLike[str]) -> Path:
    """Create the output directory `path` (and its parents) if needed; OutputPathError (one
    line) when it cannot be: a file in the way, no permission, a read-only file system."""
    target = Path(os.fspath(path))
    if target.exists() and not target.is_dir():
        raise OutputPathError(f"cannot write into {target}: it is a file, not a directory")
    try:
        target.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise OutputPathError(f"cannot create directory {target}: a file is in the way") from None
    except OSError as exc:
        raise OutputPathError(f"cannot create directory {target}: "
                              f"{exc.strerror or type(exc).__name__}") from None
    if not os.access(target, os.W_OK | os.X_OK):
        raise OutputPathError(f"cannot write into {target}: directory is not writable")
    return target


class _Pending:
    """A temporary file beside its target, waiting to be renamed onto it."""

    def __init__(self, target: Path, mode: str, encoding: str) -> None:
        if mode not in _MODES:
            raise ValueError(f"mode: expected one of {list(_MODES)}, got {mode!r}")
        self.target = target
        self.owned = False                      # True while the temporary file is ours
        try:
            fd, name = tempfile.mkstemp(dir=target.parent,
                                        prefix=f".{target.name}.{_TMP_TAG}{os.getpid()}.",
                                        suffix=".tmp")
        except OSError as exc:
            raise OutputPathError(_describe_os_error(target, exc)) from exc
        self.tmp = Path(name)
        self.owned = True
        try:
            os.chmod(fd, self._file_mode())
            if mode == "wb":
                self.file: IO[Any] = os.fdopen(fd, "wb")
            else:
                self.file = os.fdopen(fd, "w", encoding=encoding, newline="")
        except BaseException:
            os.close(fd)
            self.discard()
            raise

    def _file_mode(self) -> int:
        try:
            return self.target.stat().st_mode & 0o7777    # replacing: keep the permissions
        except OSError:
            return 0o666 & ~_umask()

    def finish(self) -> None:
        """Flush, fsync and close the temporary file."""
        try:
            self.file.flush()
            os.fsync(self.file.fileno())
            self.file.close()
        except OSError as exc:
            raise OutputPathError(_describe_os_error(self.target, exc)) from exc

    def commit(self, force: bool) -> None:
        """Rename the finished temporary file onto the target."""
        try:
            if force:
                os.replace(self.tmp, self.target)
            else:
                self._link_no_clobber()
        except OutputPathError:
            raise
        except OSError as exc:
            raise OutputPathError(_describe_os_error(self.target, exc)) from exc
        self.owned = False
        _fsync_dir(self.target.parent)

    def _link_no_clobber(self) -> None:
        """Publish without replacing a file that appeared since the check (hard link)."""
        try:
            os.link(self.tmp, self.target)
        except FileExistsError as exc:
            raise OutputExistsError(_exists_message(self.target)) from exc
        except OSError as exc:
            if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EXDEV,
                                 errno.EMLINK, errno.ENOSYS, errno.EACCES):
                raise
            # No hard links on this file system: check again, then rename.
            if self.target.exists() or self.target.is_symlink():
                raise OutputExistsError(_exists_message(self.target)) from None
            os.replace(self.tmp, self.target)
            return
        os.unlink(self.tmp)

    def discard(self) -> None:
        """Close and remove the temporary file; never raises."""
        file = getattr(self, "file", None)
        if file is not None and not file.closed:
            try:
                file.close()
            except OSError:
                pass
        if self.owned:
            try:
                os.unlink(self.tmp)
            except OSError:
                pass
            self.owned = False


def _fsync_dir(directory: Path) -> None:
    """Make a rename durable where the system supports fsync on directories."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _split_content(content: Content, mode: str | None, where: str
                   ) -> tuple[Callable[[IO[Any]], Any], str]:
    """The writer callable and file mode for `content`."""
    if isinstance(content, tuple):
        if len(content) != 2 or not callable(content[0]) or not isinstance(content[1], str):
            raise TypeError(f"{where}: expected (write_fn, mode), got {content!r}")
        if mode is not None and mode != content[1]:
            raise ValueError(f"{where}: mode {mode!r} contradicts the content's {content[1]!r}")
        return content[0], content[1]
    if isinstance(content, (bytes, bytearray, memoryview)):
        if mode not in (None, "wb"):
            raise ValueError(f"{where}: bytes content needs mode 'wb', got {mode!r}")
        data = bytes(content)
        return (lambda f: f.write(data)), "wb"
    if isinstance(content, str):
        if mode not in (None, "w"):
            raise ValueError(f"{where}: text content needs mode 'w', got {mode!r}")
        return (lambda f: f.write(content)), "w"
    if callable(content):
        return content, "w" if mode is None else mode
    raise TypeError(f"{where}: expected bytes, str or a callable taking a file object, "
                    f"got {type(content).__name__}")


def atomic_write(path: str | os.PathLike[str], content: Content, *, force: bool = False,
                 mode: str | None = None, encoding: str = "utf-8") -> Path:
    """Write a file atomically: all of it or nothing, and no overwrite without `force`.

    Parameters
    ----------
    path : str or path-like
        The output file.
    content : bytes, str, callable or (callable, mode)
        What to write: bytes (binary), text, or a callable ``write_fn(file)`` that writes to
        an open file object (text mode unless `mode` is ``"wb"``).
    force : bool, optional
        Replace an existing file (default False).
    mode : {"w", "wb"}, optional
        File mode for a callable; inferred for bytes and text.
    encoding : str, optional
        Encoding of text output (default UTF-8). Text is written without newline
        translation.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    OutputExistsError
        The file exists and `force` is False.
    OutputPathError
        The directory is missing or unwritable, or flushing or renaming failed.
    Exception
        Whatever `write_fn` raises, unchanged, after the temporary file is removed.
    """
    target = check_output_path(path, force=force)
    write_fn, file_mode = _split_content(content, mode, "atomic_write")
    pending = _Pending(target, file_mode, encoding)
    try:
        write_fn(pending.file)
        pending.finish()
        pending.commit(force)
    except BaseException:
        pending.discard()
        raise
    return target


@contextmanager
def atomic_output(path: str | os.PathLike[str], force: bool = False, mode: str = "w",
                  encoding: str = "utf-8") -> Iterator[IO[Any]]:
    """Context manager yielding a file object that becomes `path` only on success.

    Parameters
    ----------
    path : str or path-like
        The output file; checked on entry.
    force : bool, optional
        Replace an existing file (default False).
    mode : {"w", "wb"}, optional
        Text (default, no newline translation) or binary.
    encoding : str, optional
        Encoding in text mode (default UTF-8).

    Yields
    ------
    file object
        A temporary file in the target's directory. If the block raises, it is removed
        and the target is left untouched.

    Raises
    ------
    OutputExistsError, OutputPathError
        As :func:`atomic_write`.
    """
    target = check_output_path(path, force=force)
    pending = _Pending(target, mode, encoding)
    try:
        yield pending.file
        pending.finish()
        pending.commit(force)
    except BaseException:
        pending.discard()
        raise


def atomic_write_group(outputs: Mapping[str | os.PathLike[str], Content], *,
                       force: bool = False, encoding: str = "utf-8") -> list[Path]:
    """Write several files that belong together (e.g. a CSV and its plot).

    All targets are checked before anything is written, then every file is written to its
    temporary file, and only when all are complete are they renamed into place. A failure
    while writing leaves none of the targets changed.

    Parameters
    ----------
    outputs : mapping of path to content
        Each content as for :func:`atomic_write`; give ``(write_fn, "wb")`` for a binary
        callable (e.g. ``(lambda f: fig.savefig(f, format="png"), "wb")``).
    force : bool, optional
        Replace existing files (default False).
    encoding : str, optional
        Encoding of text outputs (default UTF-8).

    Returns
    -------
    list of Path
        The written files, in the order given.

    Raises
    ------
    OutputExistsError
        One of the files exists and `force` is False (nothing is written).
    OutputPathError
        A directory is missing or unwritable, two entries name the same file, or a rename
        failed (the message lists the files already in place).
    """
    targets: list[Path] = []
    writers: list[tuple[Callable[[IO[Any]], Any], str]] = []
    seen: dict[str, Path] = {}
    for path, content in outputs.items():
        target = check_output_path(path, force=force)
        key = os.path.normcase(os.path.abspath(target))
        if key in seen:
            raise OutputPathError(f"cannot write {target}: named twice in one group "
                              f"(also as {seen[key]})")
        seen[key] = target
        targets.append(target)
        writers.append(_split_content(content, None, f"output {target}"))
    pendings: list[_Pending] = []
    done: list[Path] = []
    try:
        for target, (write_fn, file_mode) in zip(targets, writers):
            pending = _Pending(target, file_mode, encoding)
            pendings.append(pending)
            write_fn(pending.file)
            pending.finish()
        for target, pending in zip(targets, pendings):
            try:
                pending.commit(force)
            except OutputPathError as exc:
                if done:
                    written = ", ".join(str(p) for p in done)
                    raise type(exc)(f"{exc}; already written: {written}") from exc
                raise
            done.append(target)
    except BaseException:
        for pending in pendings:
            pending.discard()
        raise
    return targets
