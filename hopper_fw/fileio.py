"""Writing output files so that a failed command never leaves half a file behind."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from hopper_fw.errors import InputError


def write_atomic(path: str | Path, data: str | bytes) -> None:
    """Writes ``data`` to a temporary file beside ``path``, then renames it into place."""
    path = Path(path)
    raw = data.encode() if isinstance(data, str) else data
    directory = path.parent if str(path.parent) else Path(".")
    if not directory.is_dir():
        raise InputError(f"{path}: cannot write: directory {directory} does not exist")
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
