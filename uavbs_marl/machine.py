"""What a measurement ran on: CPU model, core count, platform and the versions that set the speed."""

from __future__ import annotations

import importlib.metadata
import os
import platform
import time
from pathlib import Path

import numba
import numpy


def torch_version() -> str:
    """torch's installed version, read from its metadata: importing torch takes 1.7 s here."""
    try:
        return importlib.metadata.version("torch")
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def machine() -> dict:
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
            "numpy": numpy.__version__, "numba": numba.__version__, "torch": torch_version(),
            "date": time.strftime("%Y-%m-%d %H:%M")}
