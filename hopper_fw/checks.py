"""Range checks for configuration fields, stated once where each dataclass is made.

Each raises :class:`~hopper_fw.errors.InputError` with the field as its ``key``.
"""

from __future__ import annotations

import math
import re

from hopper_fw.errors import InputError

NAME_RE = re.compile(r"[a-z][a-z0-9_]*\Z")
MAX_NAME = 48
"""Longest build name: it prefixes every C identifier and file name of the build."""
MAX_DESCRIPTION = 200
STANDARD_HEADERS = frozenset(
    # C11 and POSIX headers, and glibc's internal ones that they include: a build
    # named like one would shadow it for every source compiled with -I OUTDIR
    "assert complex ctype errno fenv float inttypes iso646 limits locale math setjmp signal "
    "stdalign stdarg stdatomic stdbool stddef stdint stdio stdlib stdnoreturn string tgmath "
    "threads time uchar wchar wctype aio cpio dirent dlfcn fcntl fnmatch glob grp iconv "
    "langinfo libgen monetary mqueue ndbm netdb nl_types poll pthread pwd regex sched "
    "search semaphore spawn strings stropts syslog tar termios trace ulimit unistd utime "
    "utmpx wordexp features alloca endian malloc memory newlib reent".split()
)


def whole(key: str, value, low: int, high: int | None = None) -> int:
    """``value`` if it is an int (not a bool) in [low, high] (no upper bound: None)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise InputError(f"expected a whole number, got {value!r}", key)
    if value < low or (high is not None and value > high):
        rule = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise InputError(f"must be {rule}, got {value}", key)
    return value


def real(
    key: str, value, low: float = -math.inf, high: float = math.inf, *, open_low: bool = False
) -> float:
    """``value`` as a finite float in [low, high] ((low, high] with ``open_low``)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"expected a number, got {value!r}", key)
    value = float(value)
    if not math.isfinite(value):
        raise InputError(f"must be finite, got {value!r}", key)
    if (value <= low if open_low else value < low) or value > high:
        if high == math.inf:
            rule = f"> {low:g}" if open_low else f">= {low:g}"
        else:
            rule = f"in {'(' if open_low else '['}{low:g}, {high:g}]"
        raise InputError(f"must be {rule}, got {value!r}", key)
    return value


def c_name(key: str, value) -> str:
    """``value`` if it can name a build: a lower-case C identifier of at most
    :data:`MAX_NAME` characters that is no standard header's name."""
    if not isinstance(value, str) or not NAME_RE.match(value):
        raise InputError(
            f"must be a C identifier in lower case ([a-z][a-z0-9_]*), got {value!r}", key
        )
    if len(value) > MAX_NAME:
        raise InputError(f"at most {MAX_NAME} characters, got {len(value)}", key)
    if value in STANDARD_HEADERS:
        raise InputError(
            f"{value!r} would shadow the standard header <{value}.h>; choose another name", key
        )
    return value


def comment_text(key: str, value) -> str:
    """``value`` if it can stand in a C comment as it is: one line of printable ASCII of
    at most :data:`MAX_DESCRIPTION` characters without ``*/``, ``/*`` or ``??``
    (a trigraph, replaced even inside comments)."""
    if not isinstance(value, str):
        raise InputError(f"expected text, got {value!r}", key)
    bad = next((c for c in value if not " " <= c <= "~"), None)
    if bad is not None:
        raise InputError(f"one line of printable ASCII only, got {bad!r}", key)
    for seq in ("*/", "/*", "??"):
        if seq in value:
            raise InputError(f"{seq!r} cannot stand in a C comment", key)
    if len(value) > MAX_DESCRIPTION:
        raise InputError(f"at most {MAX_DESCRIPTION} characters, got {len(value)}", key)
    return value
