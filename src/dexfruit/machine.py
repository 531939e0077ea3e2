"""The processor a figure was measured on, named as `/proc/cpuinfo` names it."""

from __future__ import annotations

import platform
from pathlib import Path


def cpu_name() -> str:
    """E.g. "Intel(R) Xeon(R) Processor @ 2.00GHz"; the platform's word where there is no
    /proc/cpuinfo."""
    cpuinfo = Path("/proc/cpuinfo")
    lines = cpuinfo.read_text().splitlines() if cpuinfo.exists() else []
    names = [line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")]
    return names[0] if names else platform.processor() or platform.machine()
