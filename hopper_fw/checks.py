"""Range checks for configuration fields, stated once where each dataclass is made.

Each raises :class:`~hopper_fw.errors.InputError` with the field as its ``key``.  Also
the named checks a verification runs (:class:`Check`, :class:`CheckList`: verify's
report and check-log's).
"""

from __future__ import annotations

import math
import re
import unicodedata
from dataclasses import dataclass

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


_UNPRINTABLE = frozenset(("Cc", "Cf", "Cs", "Zl", "Zp"))
"""Unicode categories refused in text read from a file: control and format characters,
lone surrogates, line and paragraph separators (any of them would break, hide or forge a
printed line)."""


def line_problem(value: str) -> str | None:
    """Why the text ``value`` would not print as one line of what it says (a control
    character, a newline, a line separator, a bidirectional override, a lone surrogate),
    None when it would."""
    if value.isascii() and value.isprintable():
        return None
    bad = next((c for c in value if unicodedata.category(c) in _UNPRINTABLE), None)
    if bad is None:
        return None
    return f"holds the control character {bad!r} ({value[:40]!r}): text must be one line"


def escaped(value: str) -> str:
    """``value`` with every character :func:`line_problem` refuses written as its Python
    escape (``\\n``, ``\\x1b``, ``\\u2028``): what is printed of it is one line."""
    if value.isascii() and value.isprintable():
        return value
    return "".join(repr(c)[1:-1] if unicodedata.category(c) in _UNPRINTABLE else c for c in value)


def whole(key: str, value, low: int, high: int | None = None) -> int:
    """``value`` if it is an int (not a bool) in [low, high] (no upper bound: None)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise InputError(f"expected a whole number, got {shown(value)}", key)
    if value < low or (high is not None and value > high):
        rule = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise InputError(f"must be {rule}, got {shown(value)}", key)
    return value


def real(
    key: str, value, low: float = -math.inf, high: float = math.inf, *, open_low: bool = False
) -> float:
    """``value`` as a finite float in [low, high] ((low, high] with ``open_low``)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"expected a number, got {shown(value)}", key)
    try:
        value = float(value)
    except OverflowError:
        value = math.inf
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


def text(key: str, value, longest: int = 10_000) -> str:
    """``value`` if it is text of one line (see :func:`line_problem`), at most
    ``longest`` characters."""
    if not isinstance(value, str):
        raise InputError(f"expected text, got {shown(value)}", key)
    bad = line_problem(value)
    if bad:
        raise InputError(bad, key)
    if len(value) > longest:
        raise InputError(f"at most {longest} characters, got {len(value)}", key)
    return value


def boolean(key: str, value) -> bool:
    if not isinstance(value, bool):
        raise InputError(f"expected true or false, got {shown(value)}", key)
    return value


def choice(key: str, value, options) -> str:
    """``value`` if it is one of ``options`` (texts)."""
    if not isinstance(value, str) or value not in options:
        raise InputError(f"expected one of {', '.join(options)}, got {shown(value)}", key)
    return value


def record(key: str, value) -> dict:
    """``value`` if it is a mapping (a JSON object)."""
    if not isinstance(value, dict):
        raise InputError(f"expected an object, got {shown(value)}", key)
    return value


def items(key: str, value, low: int = 0, high: int | None = None) -> list:
    """``value`` if it is a list of ``low`` to ``high`` (None: any number of) items."""
    if not isinstance(value, list):
        raise InputError(f"expected a list, got {shown(value)}", key)
    if len(value) < low or (high is not None and len(value) > high):
        many = f"{low}" if high == low else f"{low} to {high}" if high else f"at least {low}"
        raise InputError(f"expected {many} items, got {len(value)}", key)
    return value


def shown(value) -> str:
    """``value`` as an error message shows it: its repr, cut to 40 characters (a list of
    thousands of numbers is not repeated back)."""
    if isinstance(value, list):
        return f"a list of {len(value)}"
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, int) and value.bit_length() > 1024:  # no float, nor repr past 4300
        return f"an integer of {value.bit_length()} bits"
    text = repr(value)
    return text if len(text) <= 40 else text[:36] + " ..."


NUMBER, WHOLE, TEXT, BOOL = "a number", "a whole number", "text", "true or false"
"""Shapes of a field (see :func:`shaped`)."""
_SCALARS = {
    NUMBER: lambda key, v: real(key, v),
    WHOLE: lambda key, v: whole(key, v, -(2**63)),
    TEXT: lambda key, v: text(key, v),
    BOOL: lambda key, v: boolean(key, v),
}


def shaped(key: str, value, shape):
    """``value`` if it has ``shape``: one of NUMBER (finite), WHOLE, TEXT (one line),
    BOOL; None (null); a tuple of such (any one of them, e.g. ``(NUMBER, None)``); a list
    ``[s]`` (a list whose every item has shape s); a dict (an object whose listed keys
    have their shapes where present: the record of an earlier version may lack some; keys
    not listed are not read).  For the fields a reader keeps as a record, not as values:
    each is checked all the same, naming its key."""
    if isinstance(shape, tuple):
        if value is None and None in shape:
            return value
        for s in shape:
            if s is None:
                continue
            try:
                return shaped(key, value, s)
            except InputError as exc:
                if isinstance(s, (list, dict)) and isinstance(value, type(s)):
                    raise exc from None  # the right container, wrong inside: say where
        names = [("null" if s is None else s if isinstance(s, str) else _kind(s)) for s in shape]
        raise InputError(f"expected {' or '.join(names)}, got {shown(value)}", key)
    if shape is None:
        if value is not None:
            raise InputError(f"expected null, got {shown(value)}", key)
        return value
    if isinstance(shape, list):
        for i, v in enumerate(items(key, value)):
            shaped(f"{key}[{i}]", v, shape[0])
        return value
    if isinstance(shape, dict):
        for name, sub in shape.items():
            if name in record(key, value):
                shaped(f"{key}.{name}", value[name], sub)
        return value
    return _SCALARS[shape](key, value)


def _kind(shape) -> str:
    return "a list" if isinstance(shape, list) else "an object"


def at(node, path: str, below: str = ""):
    """The field at the dotted ``path`` of the parsed object ``node`` (itself at ``below``
    in its file); one that is missing, or below something not an object, is an
    InputError naming it."""
    where = [below] if below else []
    for key in path.split("."):
        record(".".join(where) or "(the document)", node)
        where.append(key)
        if key not in node:
            raise InputError("missing (required)", ".".join(where))
        node = node[key]
    return node


def keyed(path: str, make, rename: dict | None = None):
    """``make()``, e.g. a model dataclass that checks its own fields: the InputError it
    raises names its key below ``path`` (a key in ``rename``: that key instead)."""
    try:
        return make()
    except InputError as exc:
        key = (rename or {}).get(exc.key) or ".".join(k for k in (path, exc.key) if k)
        raise InputError(exc.detail, key or None) from None


@dataclass(frozen=True)
class Check:
    """One named check of a verification (verify, check-log): passed or not, and what
    it found."""

    name: str
    passed: bool
    detail: str


class CheckList:
    """The checks a report ran, in order (``self.checks``, a list of :class:`Check`)."""

    checks: list[Check]

    def add(self, name: str, passed: bool, detail: str) -> None:
        self.checks.append(Check(name, bool(passed), detail))

    @property
    def ok(self) -> bool:
        return all(c.passed for c in self.checks)

    @property
    def failed(self) -> list[str]:
        return [c.name for c in self.checks if not c.passed]
