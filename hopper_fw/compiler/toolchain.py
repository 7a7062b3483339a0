"""Cross-compiling the generated sources for a Cortex-M4 and reading the flash used."""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

ARM_FLAGS = ["-mcpu=cortex-m4", "-mthumb", "-Os", "-std=c99", "-Wall", "-Wextra", "-Werror"]


def cortex_m4_sizes(source: str | Path, include_dir: str | Path) -> dict[str, int]:
    """Bytes per section of ``source`` built for a Cortex-M4, from ``arm-none-eabi-size -A``.

    Built with -fdata-sections so that each table is a section of its own
    (``.rodata.<prefix>_<axis>_vel``).  Raises FileNotFoundError without the toolchain.
    """
    gcc, size = shutil.which("arm-none-eabi-gcc"), shutil.which("arm-none-eabi-size")
    if gcc is None or size is None:
        raise FileNotFoundError("arm-none-eabi-gcc (Debian: gcc-arm-none-eabi) is not installed")
    with tempfile.TemporaryDirectory(prefix="hopper-arm-") as tmp:
        obj = Path(tmp) / "out.o"
        res = subprocess.run(
            [
                gcc,
                *ARM_FLAGS,
                "-fdata-sections",
                "-ffunction-sections",
                "-I",
                str(include_dir),
                "-c",
                str(source),
                "-o",
                str(obj),
            ],
            capture_output=True,
            text=True,
        )
        if res.returncode != 0:
            raise RuntimeError(res.stderr.strip())
        out = subprocess.run([size, "-A", str(obj)], capture_output=True, text=True, check=True)
    sections = {}
    for line in out.stdout.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith(".") and parts[1].isdigit():
            sections[parts[0]] = int(parts[1])
    return sections
