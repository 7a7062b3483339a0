"""Stage 2: compile a plan into fixed-point tables, C sources and a build manifest."""

from hopper_fw.compiler.build import Build, compile_plan
from hopper_fw.compiler.config import AxisFormat, FirmwareConfig
from hopper_fw.compiler.manifest import Manifest, read_manifest
from hopper_fw.compiler.verify import VerifyReport, verify_build

__all__ = ["Build", "compile_plan", "AxisFormat", "FirmwareConfig", "Manifest", "read_manifest",
           "VerifyReport", "verify_build"]
