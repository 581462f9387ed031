"""Writing outputs: paths checked before any work starts, atomic replacement through unique temporaries, and the
temporaries of dead processes cleared.

Contract (docs/design.md, "Bad input"): an output is never an input of its own command (the mission, its tree,
any file of its model folder), never a file of the installed package, never a folder, device or pipe, and never a
symbolic link unless ``--force`` is given and the link points at a regular file the user owns (then that file is
written). A temporary is ``.NAME.PID.XXXXXXXX.tmp`` beside its target: created with ``O_EXCL`` (never through a link,
never shared by two writers), short enough to exist for any valid target name, and removed on an error or a
signal; one that a killed process left is removed by the next command that writes into that folder.
"""

from __future__ import annotations

import os
import re
import stat
import tempfile
from pathlib import Path
from typing import Iterable

from .shipped import folder
from .specfile import SpecError, stat_or_none

NAME_MAX = 255  # bytes in one path component (Linux, macOS)
MIN_FREE_BYTES = 256 * 1024  # an output folder with less free space than this is full: refused before the work
_TMP_NAME = re.compile(r"^\..+\.(\d+)(?:\.[A-Za-z0-9_]{8})?\.tmp$")
_MAX_SCAN = 10_000  # entries of a folder looked at for stale temporaries
_LIVE: set[str] = set()  # this process's open temporaries (`discard_temporaries` removes them)


def package_roots() -> list[Path]:
    """The folders of the installed package: its code and models, and the built-in trees and missions (which an
    editable install keeps at the top of the repository)."""
    roots = [Path(__file__).resolve().parent]
    for package in ("infer_bt.trees", "infer_bt.missions"):
        try:
            roots.append(folder(package).resolve())
        except (ModuleNotFoundError, OSError):
            continue
    return roots


def _inside(path: Path, root: Path) -> bool:
    return path == root or root in path.parents


def _same(a: Path, b: str | Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except (OSError, ValueError):
        return a == Path(b).resolve()


def check_output(path: str | Path, option: str, inputs: Iterable[str | Path] = (), force: bool = False) -> Path:
    """Check, before any work starts, that ``path`` may be written as a regular file; returns the path to write (a
    symbolic link's target with ``force``).

    Args:
        path: the output file.
        option: the option that named it (``--json``, ``--out``), for the message.
        inputs: every file the command reads (mission, tree, model files); none of them may be written.
        force: write through a symbolic link to a regular file the user owns.

    Raises:
        SpecError: naming ``path`` and ``option``: a folder, a device, pipe or socket, a link (without ``force``),
            an input, a file of the installed package, a name too long, a folder that cannot be written or is full.
    """
    path = Path(path)
    if "\0" in str(path):
        raise SpecError(path, None, option, "the path holds a NUL character")
    if len(os.fsencode(path.name)) > NAME_MAX:
        raise SpecError(path, None, option, f"the file name is longer than {NAME_MAX} bytes")
    target = path
    if path.is_symlink():
        st = stat_or_none(path)
        if not force:
            raise SpecError(path, None, option, "is a symbolic link; refusing to write through it (--force writes "
                            "to its target when that is a regular file you own)")
        if st is None or not stat.S_ISREG(st.st_mode) or st.st_uid != os.getuid():
            raise SpecError(path, None, option, "is a symbolic link to something other than a regular file you own; "
                            "refusing to write through it, --force or not")
        target = path.resolve()
    st = stat_or_none(target)
    if st is not None:
        if stat.S_ISDIR(st.st_mode):
            raise SpecError(path, None, option, "is a folder; give a file path")
        if not stat.S_ISREG(st.st_mode):
            raise SpecError(path, None, option, "is not a regular file (a device, a pipe or a socket); refusing to "
                            "replace it")
    _check_place(path, target.resolve(), option, inputs, "refusing to overwrite it")
    parent = target.parent
    _probe(path, target, option)
    clear_stale(parent)
    if free_bytes(parent) < MIN_FREE_BYTES:
        raise SpecError(path, None, option, f"cannot write there: the filesystem is full ({free_bytes(parent):,} bytes "
                        "free)")
    return target


def check_output_folder(path: str | Path, option: str, inputs: Iterable[str | Path] = ()) -> Path:
    """An output folder (a link to one is followed): created if missing; refused when it is a file, inside the
    installed package, one of the inputs, or cannot be written."""
    path = Path(path)
    st = stat_or_none(path)
    if st is not None and not stat.S_ISDIR(st.st_mode):
        raise SpecError(path, None, option, "is a file, not a folder; give a folder path")
    _check_place(path, path.resolve(), option, inputs, "give another folder")
    _probe(path, path / "probe", option)
    clear_stale(path)
    return path


def _check_place(path: Path, resolved: Path, option: str, inputs: Iterable[str | Path], instead: str) -> None:
    """``resolved`` is neither inside the installed package nor one of ``inputs``."""
    for root in package_roots():
        if _inside(resolved, root):
            raise SpecError(path, None, option, f"is inside the installed infer-bt package ({root}); write outputs "
                            "elsewhere")
    for i in inputs:
        if _same(resolved, i):
            raise SpecError(path, None, option, f"is an input of this command ({i}); {instead}")


def _probe(path: Path, target: Path, option: str) -> None:
    """Create ``target``'s folder and a temporary beside ``target`` (then remove it): the place can be written."""
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, probe = _make_temporary(target)
        os.close(fd)
        discard(probe)
    except OSError as e:
        raise SpecError(path, None, option, f"cannot write there: {e.strerror or e}") from None


def _make_temporary(path: Path) -> tuple[int, str]:
    """A new temporary beside ``path`` (``O_EXCL``: never an existing file or a link), registered as live."""
    stem = os.fsencode(path.name)[:80].decode("utf-8", "ignore")
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{stem}.{os.getpid()}.", suffix=".tmp")
    _LIVE.add(tmp)
    return fd, tmp


def temporary(path: str | Path) -> tuple[int, Path]:
    """Create a unique temporary beside ``path`` for a writer that renames it into place (`commit`); its mode is
    what a plain ``open`` would give (mkstemp makes 0600)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _make_temporary(path)
    umask = os.umask(0)
    os.umask(umask)
    os.fchmod(fd, 0o666 & ~umask)
    return fd, Path(tmp)


def commit(tmp: str | Path, path: str | Path) -> None:
    """Rename a finished temporary into place (atomic on one filesystem)."""
    os.replace(tmp, path)
    _LIVE.discard(str(tmp))


def discard(tmp: str | Path) -> None:
    """Remove a temporary (no error if it is gone)."""
    _LIVE.discard(str(tmp))
    try:
        os.unlink(tmp)
    except FileNotFoundError:
        pass


def discard_temporaries() -> None:
    """Remove every temporary this process still has open: on a signal or an error before its output was whole."""
    for tmp in list(_LIVE):
        try:
            discard(tmp)
        except OSError:
            continue


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True
    return True


def clear_stale(folder: str | Path) -> list[Path]:
    """Remove the temporaries that processes no longer running left in ``folder`` (regular files of ours named as
    `temporary` names them); returns what was removed."""
    removed = []
    try:
        with os.scandir(folder) as it:
            for n, entry in enumerate(it):
                if n >= _MAX_SCAN:
                    break
                m = _TMP_NAME.match(entry.name)
                if not m or int(m.group(1)) == os.getpid() or _alive(int(m.group(1))):
                    continue
                st = entry.stat(follow_symlinks=False)
                if stat.S_ISREG(st.st_mode) and st.st_uid == os.getuid():
                    os.unlink(entry.path)
                    removed.append(Path(entry.path))
    except OSError:
        pass  # a folder we cannot list or clean: the check that matters (can we write) is check_output's
    return removed


def write_atomic(path: str | Path, data: bytes | str) -> None:
    """Write a file so readers see either the old or the whole new content, never a partial one. Only regular files
    are replaced: a device, pipe or folder at ``path`` is an `OSError`, left as it was. On any error (a full disk) the
    temporary is removed and the old file stays."""
    path = Path(path)
    st = stat_or_none(path)
    if st is not None and not stat.S_ISREG(st.st_mode):
        raise IsADirectoryError(f"{path} is not a regular file; refusing to replace it") if stat.S_ISDIR(st.st_mode) \
            else OSError(f"{path} is not a regular file; refusing to replace it")
    fd, tmp = temporary(path)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        commit(tmp, path)
    except BaseException:
        discard(tmp)
        raise


def free_bytes(folder: str | Path) -> int:
    """Bytes an unprivileged writer may still use on ``folder``'s filesystem (0 when it cannot be asked)."""
    try:
        st = os.statvfs(folder)
    except OSError:
        return 0
    return st.f_bavail * st.f_frsize
