"""Stage 2: compile a plan into fixed-point tables, C sources and a build manifest.

Names are imported on use: the streamer reads only :mod:`.manifest` and
should not pay for the planner's scipy on a small bench computer.
"""

from hopper_fw._lazy import lazy_getattr

__all__ = [
    "Compiled",
    "compile_set",
    "AxisFormat",
    "FirmwareConfig",
    "Manifest",
    "read_manifest",
    "VerifyReport",
    "verify_build",
]

_WHERE = {
    "Compiled": "build",
    "compile_set": "build",
    "AxisFormat": "config",
    "FirmwareConfig": "config",
    "Manifest": "manifest",
    "read_manifest": "manifest",
    "VerifyReport": "verify",
    "verify_build": "verify",
}

__getattr__ = lazy_getattr(__name__, _WHERE)
