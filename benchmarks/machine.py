"""What the benchmarks print about the machine they ran on."""

from __future__ import annotations

import os
import platform
from pathlib import Path

import numpy as np


def cpu_model() -> str:
    """Return the CPU's model name (``/proc/cpuinfo``), or what ``platform`` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def banner() -> str:
    """Return the line a benchmark prints first: CPU, cores, platform, Python, numpy and the load average now."""
    return (
        f"machine: {cpu_model()}, {os.cpu_count()} CPU(s), {platform.platform()}, Python {platform.python_version()}, "
        f"numpy {np.__version__}; load average before {os.getloadavg()}"
    )
