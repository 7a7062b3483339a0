"""Writing output files so that a failed command never leaves half a file behind."""

from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path

from hopper_fw.errors import InputError

MAX_INPUT = 64 << 20
"""Largest input file read (bytes): a profile, plan or manifest is far smaller."""


def read_input(path: str | Path, what: str, limit: int = MAX_INPUT) -> bytes:
    """The bytes of ``path``, a regular file of at most ``limit`` bytes; anything else
    (missing, a directory, a FIFO or device, too large) is an InputError naming it."""
    try:
        st = os.stat(path)
    except OSError as exc:
        raise InputError(f"{path}: cannot read {what}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{path}: cannot read {what}: not a regular file")
    if st.st_size > limit:
        raise InputError(
            f"{path}: cannot read {what}: {st.st_size} bytes, more than the"
            f" {limit} a {what} may have"
        )
    try:
        with open(path, "rb") as f:
            data = f.read(limit + 1)
    except OSError as exc:
        raise InputError(f"{path}: cannot read {what}: {exc.strerror or exc}") from None
    if len(data) > limit:
        raise InputError(f"{path}: cannot read {what}: more than {limit} bytes")
    return data


def check_output(path: str | Path, inputs=()) -> None:
    """Refuses to write ``path`` over anything but a regular file (a device node, FIFO,
    socket or directory would be replaced) or over one of ``inputs``."""
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return
    except OSError as exc:
        raise InputError(f"{path}: cannot write: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{path}: refusing to write: it exists and is not a regular file")
    for other in inputs:
        try:
            if other is not None and os.path.samefile(path, other):
                raise InputError(f"{path}: refusing to write: it is the input {other}")
        except OSError:
            continue


def write_atomic(path: str | Path, data: str | bytes, inputs=()) -> None:
    """Writes ``data`` to a temporary file beside ``path``, then renames it into place;
    refuses a ``path`` that is not a regular file or is one of ``inputs``."""
    path = Path(path)
    raw = data.encode() if isinstance(data, str) else data
    directory = path.parent if str(path.parent) else Path(".")
    if not directory.is_dir():
        raise InputError(f"{path}: cannot write: directory {directory} does not exist")
    check_output(path, inputs)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    except OSError as exc:
        raise InputError(f"{path}: cannot write: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(raw)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(exc, OSError):
            raise InputError(f"{path}: cannot write: {exc.strerror or exc}") from None
        raise


def content_checksum(doc: dict) -> str:
    """'sha256:<hex>' of the canonical JSON of ``doc`` without its own 'checksum' key."""
    import hashlib
    import json

    body = {k: v for k, v in doc.items() if k != "checksum"}
    canon = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return "sha256:" + hashlib.sha256(canon.encode()).hexdigest()
