"""Building the C++ harnesses in ``benchmarks/pcl/`` against Debian's ``libpcl-dev`` (PCL 1.13), for the
benchmarks that put our code beside PCL's."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path


def build_harness(source: Path, binary: Path, packages: tuple[str, ...]) -> str | None:
    """Compile ``source`` into ``binary`` with the pkg-config flags of ``packages`` unless it is up to date;
    returns None when the binary is ready, else why PCL is skipped."""
    if binary.exists() and binary.stat().st_mtime >= source.stat().st_mtime:
        return None
    compiler = shutil.which("g++")
    if compiler is None or shutil.which("pkg-config") is None:
        return "g++ or pkg-config not found"
    flags = subprocess.run(["pkg-config", "--cflags", "--libs", *packages], capture_output=True, text=True)
    if flags.returncode != 0:
        return "PCL not found by pkg-config (install it with: apt-get install -y libpcl-dev)"
    binary.parent.mkdir(parents=True, exist_ok=True)
    cmd = [compiler, "-O2", "-std=c++17", "-o", str(binary), str(source), *flags.stdout.split()]
    print("building PCL harness:", " ".join(cmd))
    built = subprocess.run(cmd, capture_output=True, text=True)
    if built.returncode != 0:
        return f"building the harness failed:\n{built.stderr[-2000:]}"
    return None
