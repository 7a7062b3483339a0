"""The hopper-fw exception tree.

Every error a user can cause or meet derives from :class:`HopperError` and
also from the matching built-in exception (as python-can does with
``CanTimeoutError(CanError, TimeoutError)``), so callers may catch either.
Each class carries the process exit status the CLI maps it to.
"""

from __future__ import annotations


class HopperError(Exception):
    """Base of every hopper-fw error; ``exit_code`` is the CLI's exit status."""

    exit_code = 1


class InputError(HopperError, ValueError):
    """Bad input: a file or argument that cannot be used as given (exit 2).

    ``key``: the field (or dotted path, e.g. ``start.l``) the problem is in, set
    where the error is raised, so that a reader can point at its source line
    without parsing the text; ``detail``: the message without the key.
    ``str()`` is ``"key: detail"``.
    """

    exit_code = 2

    def __init__(self, detail: str, key: str | None = None) -> None:
        super().__init__(f"{key}: {detail}" if key else detail)
        self.detail = detail
        self.key = key


class ProfileError(InputError):
    """A profile (YAML) that is malformed, incomplete or non-physical."""


class PlanFileError(InputError):
    """A plan file (JSON) that is missing, damaged or of another format."""


class ManifestError(InputError):
    """A build directory whose manifest is missing, damaged or of another format."""


class PlanningError(HopperError, RuntimeError):
    """The planner could not reach the goal within the limits (exit 3).

    ``failure``: the maneuver's typed record (a
    :class:`~hopper_fw.planner.result.Failure`: kind, evidence, message, index), None
    for an error about several maneuvers (a library's gaps).
    """

    exit_code = 3

    def __init__(self, message: str, failure=None) -> None:
        super().__init__(message)
        self.failure = failure


class CompileError(InputError):
    """A plan that cannot be compiled as configured, e.g. a value overflows its type."""


class ResolutionError(CompileError):
    """An LSB too fine for the plan: a value out of its type or of the coefficient form's
    exact range, or a played sum the zero-order hold's samples cannot match within 1 LSB
    per tick; a coarser LSB would do (``lsb: auto`` escalates on it)."""


class VerifyError(HopperError, RuntimeError):
    """A verification check on a compiled artifact failed (exit 4)."""

    exit_code = 4


class StreamError(HopperError, RuntimeError):
    """Streaming was aborted (exit 5)."""

    exit_code = 5


class StreamInterruptedError(StreamError):
    """Streaming stopped by SIGINT (exit 130), after the safe stop."""

    exit_code = 130
