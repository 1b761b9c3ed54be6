"""Safe output files: no overwrite without force, nothing half-written, clear errors."""

import errno
import os
import stat

import pytest

from tlw.plant import atomic
from tlw.plant.atomic import (
    OutputPathError, OutputExistsError, atomic_output, atomic_write, atomic_write_group,
    check_output_path,
)


def _leftovers(directory):
    """Temporary files left in a directory."""
    return sorted(p.name for p in directory.iterdir() if p.name.endswith(".tmp"))


def _one_line(exc):
    text = str(exc)
    assert "\n" not in text
    return text


class Boom(RuntimeError):
    pass


# -- writing -----------------------------------------------------------------------------------


def test_writes_text_bytes_and_callables(tmp_path):
    assert atomic_write(tmp_path / "a.txt", "héllo\n").read_text(encoding="utf-8") == "héllo\n"
    assert atomic_write(tmp_path / "b.bin", b"\x00\x01").read_bytes() == b"\x00\x01"
    atomic_write(tmp_path / "c.txt", lambda f: f.write("text\r\n"))
    assert (tmp_path / "c.txt").read_bytes() == b"text\r\n"          # no newline translation
    atomic_write(tmp_path / "d.bin", lambda f: f.write(b"raw"), mode="wb")
    atomic_write(tmp_path / "e.bin", (lambda f: f.write(b"raw"), "wb"))
    assert (tmp_path / "d.bin").read_bytes() == (tmp_path / "e.bin").read_bytes() == b"raw"
    assert _leftovers(tmp_path) == []


def test_returns_path_and_accepts_str(tmp_path):
    out = atomic_write(str(tmp_path / "a.txt"), "x")
    assert out == tmp_path / "a.txt"


def test_new_file_permissions_follow_umask(tmp_path):
    mask = os.umask(0o027)
    try:
        path = atomic_write(tmp_path / "a.txt", "x")
    finally:
        os.umask(mask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o640


def test_refuses_to_overwrite_without_force(tmp_path):
    path = tmp_path / "a.txt"
    path.write_text("old")
    with pytest.raises(OutputExistsError) as info:
        atomic_write(path, "new")
    assert _one_line(info.value) == f"{path} exists; pass --force to overwrite"
    assert isinstance(info.value, FileExistsError) and isinstance(info.value, OutputPathError)
    assert path.read_text() == "old"
    assert _leftovers(tmp_path) == []


def test_force_overwrites_and_keeps_permissions(tmp_path):
    path = tmp_path / "a.txt"
    path.write_text("old")
    path.chmod(0o600)
    atomic_write(path, "new", force=True)
    assert path.read_text() == "new"
    assert stat.S_IMODE(path.stat().st_mode) == 0o600


def test_crash_midway_leaves_no_partial_file_nor_temp(tmp_path):
    def write(f):
        f.write("half of the data\n" * 1000)
        f.flush()
        raise Boom("disk on fire")

    with pytest.raises(Boom):
        atomic_write(tmp_path / "a.csv", write)
    assert list(tmp_path.iterdir()) == []


def test_crash_with_force_keeps_the_old_file(tmp_path):
    path = tmp_path / "a.csv"
    path.write_text("complete old file\n")

    def write(f):
        f.write("partial")
        raise Boom()

    with pytest.raises(Boom):
        atomic_write(path, write, force=True)
    assert path.read_text() == "complete old file\n"
    assert _leftovers(tmp_path) == []


def test_keyboard_interrupt_cleans_up(tmp_path):
    def write(f):
        f.write("partial")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(tmp_path / "a.csv", write)
    assert list(tmp_path.iterdir()) == []


def test_file_appearing_meanwhile_is_not_clobbered(tmp_path):
    path = tmp_path / "a.csv"

    def write(f):                       # another program creates the target meanwhile
        path.write_text("theirs")
        f.write("ours")

    with pytest.raises(OutputExistsError):
        atomic_write(path, write)
    assert path.read_text() == "theirs"
    assert _leftovers(tmp_path) == []


def test_fsync_failure_is_an_output_error(tmp_path, monkeypatch):
    def no_space(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(atomic.os, "fsync", no_space)
    with pytest.raises(OutputPathError) as info:
        atomic_write(tmp_path / "a.csv", "data")
    assert _one_line(info.value) == f"cannot write {tmp_path / 'a.csv'}: No space left on device"
    assert list(tmp_path.iterdir()) == []


# -- bad places --------------------------------------------------------------------------------


def test_missing_directory(tmp_path):
    path = tmp_path / "no" / "such" / "a.csv"
    with pytest.raises(OutputPathError) as info:
        atomic_write(path, "x")
    assert _one_line(info.value) == (f"cannot write {path}: directory {path.parent} does not "
                                     "exist")
    assert not isinstance(info.value, OutputExistsError)


def test_parent_is_a_file(tmp_path):
    (tmp_path / "plain").write_text("")
    path = tmp_path / "plain" / "a.csv"
    with pytest.raises(OutputPathError, match="is not a directory"):
        atomic_write(path, "x")


def test_target_is_a_directory(tmp_path):
    with pytest.raises(OutputPathError, match="it is a directory"):
        atomic_write(tmp_path, "x", force=True)


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0,
                    reason="needs POSIX permissions and a non-root user")
def test_unwritable_directory(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        with pytest.raises(OutputPathError) as info:
            atomic_write(locked / "a.csv", "x")
    finally:
        locked.chmod(0o700)
    assert _one_line(info.value) == (f"cannot write {locked / 'a.csv'}: directory {locked} is "
                                     "not writable")


def test_permission_denied_when_creating_the_temp_file(tmp_path, monkeypatch):
    # Works as root too: the failure of the operating system is simulated.
    def denied(*args, **kwargs):
        raise PermissionError(errno.EACCES, "Permission denied")

    monkeypatch.setattr(atomic.tempfile, "mkstemp", denied)
    with pytest.raises(OutputPathError) as info:
        atomic_write(tmp_path / "a.csv", "x")
    assert _one_line(info.value) == (f"cannot write {tmp_path / 'a.csv'}: permission denied in "
                                     f"directory {tmp_path}")


def test_check_output_path(tmp_path):
    assert check_output_path(tmp_path / "new.csv") == tmp_path / "new.csv"
    (tmp_path / "old.csv").write_text("")
    with pytest.raises(OutputExistsError):
        check_output_path(tmp_path / "old.csv")
    assert check_output_path(tmp_path / "old.csv", force=True) == tmp_path / "old.csv"


def test_bad_arguments(tmp_path):
    with pytest.raises(TypeError, match="expected bytes, str or a callable"):
        atomic_write(tmp_path / "a", 12)
    with pytest.raises(ValueError, match="mode"):
        atomic_write(tmp_path / "a", lambda f: None, mode="a")
    with pytest.raises(ValueError, match="bytes content needs mode 'wb'"):
        atomic_write(tmp_path / "a", b"x", mode="w")
    assert list(tmp_path.iterdir()) == []


# -- context manager ---------------------------------------------------------------------------


def test_atomic_output_commits_on_success(tmp_path):
    path = tmp_path / "a.txt"
    with atomic_output(path) as f:
        f.write("one\n")
        assert not path.exists()                    # nothing visible before the end
    assert path.read_text() == "one\n"
    with atomic_output(path, force=True, mode="wb") as f:
        f.write(b"two\n")
    assert path.read_bytes() == b"two\n"


def test_atomic_output_discards_on_error(tmp_path):
    path = tmp_path / "a.txt"
    with pytest.raises(Boom):
        with atomic_output(path) as f:
            f.write("partial")
            raise Boom()
    assert list(tmp_path.iterdir()) == []


def test_atomic_output_refuses_existing_on_entry(tmp_path):
    path = tmp_path / "a.txt"
    path.write_text("old")
    entered = False
    with pytest.raises(OutputExistsError):
        with atomic_output(path):
            entered = True
    assert not entered and path.read_text() == "old"


# -- groups ------------------------------------------------------------------------------------


def test_group_writes_all(tmp_path):
    out = atomic_write_group({tmp_path / "a.csv": "t_s\n", tmp_path / "a.png": b"\x89PNG",
                              tmp_path / "b.bin": (lambda f: f.write(b"B"), "wb")})
    assert out == [tmp_path / "a.csv", tmp_path / "a.png", tmp_path / "b.bin"]
    assert (tmp_path / "a.png").read_bytes() == b"\x89PNG"
    assert _leftovers(tmp_path) == []


def test_group_checks_every_target_first(tmp_path):
    (tmp_path / "a.png").write_bytes(b"old plot")
    with pytest.raises(OutputExistsError, match="a.png exists; pass --force"):
        atomic_write_group({tmp_path / "a.csv": "new", tmp_path / "a.png": b"new plot"})
    assert not (tmp_path / "a.csv").exists()
    assert (tmp_path / "a.png").read_bytes() == b"old plot"


def test_group_failure_in_one_writer_writes_none(tmp_path):
    def plot(f):
        f.write(b"half a plot")
        raise Boom()

    with pytest.raises(Boom):
        atomic_write_group({tmp_path / "a.csv": "data", tmp_path / "a.png": (plot, "wb")})
    assert list(tmp_path.iterdir()) == []


def test_group_rejects_the_same_file_twice(tmp_path):
    with pytest.raises(OutputPathError, match="named twice"):
        atomic_write_group({tmp_path / "a.csv": "1", str(tmp_path / "." / "a.csv"): "2"})
    assert list(tmp_path.iterdir()) == []


def test_group_force(tmp_path):
    (tmp_path / "a.csv").write_text("old")
    atomic_write_group({tmp_path / "a.csv": "new", tmp_path / "b.csv": "b"}, force=True)
    assert (tmp_path / "a.csv").read_text() == "new"

