"""Secret files and folders, created with their final permissions (never chmod-ed afterwards).

A file is opened with ``O_CREAT | O_EXCL | O_NOFOLLOW`` and mode 0600, a folder made with mode
0700: the umask can only take permissions away, so there is no moment when another user could
read them.  :func:`read_private` refuses a secret that others can read or that another user owns,
as ssh does with its keys.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

FILE_MODE = 0o600
DIR_MODE = 0o700


class InsecureFile(PermissionError):
    """A secret file is readable by others, owned by someone else, or a link."""


def make_private_dir(path: Path) -> Path:
    """Create the folder ``path`` with mode 0700 (its missing parents as usual); an existing one
    must already be private."""
    path = Path(path)
    if path.is_dir():
        check_private(path, directory=True)
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    os.mkdir(path, DIR_MODE)
    return path


def write_private(path: Path, data: bytes | str) -> Path:
    """Write a new file readable and writable by this user only; an existing file is an error."""
    if isinstance(data, str):
        data = data.encode()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, FILE_MODE)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
    finally:
        os.close(fd)
    return Path(path)


def check_private(path: Path, *, directory: bool = False) -> None:
    """Raise :class:`InsecureFile` unless ``path`` is ours and closed to group and others."""
    info = os.lstat(path)
    kind_ok = stat.S_ISDIR(info.st_mode) if directory else stat.S_ISREG(info.st_mode)
    if not kind_ok:
        raise InsecureFile(f"{path}: not a plain {'folder' if directory else 'file'} (a link?)")
    if info.st_uid != os.geteuid():
        raise InsecureFile(f"{path}: owned by uid {info.st_uid}, not by this user ({os.geteuid()})")
    if info.st_mode & 0o077:
        raise InsecureFile(f"{path}: mode {stat.S_IMODE(info.st_mode):04o} lets others read it; "
                           f"it must be {DIR_MODE if directory else FILE_MODE:04o}")


def read_private(path: Path) -> bytes:
    """The content of a secret file, after :func:`check_private`."""
    check_private(path)
    fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    with os.fdopen(fd, "rb") as handle:
        return handle.read()
