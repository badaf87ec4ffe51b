"""What the CPU can do, read once from its flags: the instruction set the network's kernels
use and whether bf16 runs natively. The standard library only, so that Blender's Python (the
panel's time estimate, run_estimate.py) and the backend (runtime.py) read it the same way.

bf16 is native only with AMX-BF16 or AVX512-BF16. On AVX2 machines (most laptops and
desktops) torch emulates it, tens of times slower than fp32.
"""
from __future__ import annotations

import platform


def cpu_flags(cpuinfo: str = "/proc/cpuinfo") -> frozenset:
    """The CPU's feature flags as Linux lists them (`flags`, or `Features` on ARM). Elsewhere
    none are known, and the CPU counts as one without native bf16 (fp32: always correct,
    at worst slower than an AMX machine could be)."""
    try:
        with open(cpuinfo) as f:
            for line in f:
                if line.startswith(("flags", "Features")):
                    return frozenset(line.split(":", 1)[1].split())
    except OSError:
        pass
    return frozenset()


def cpu_name(cpuinfo: str = "/proc/cpuinfo") -> str:
    try:
        with open(cpuinfo) as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "cpu"


def native_bf16(flags: frozenset) -> bool:
    return "amx_bf16" in flags or "avx512_bf16" in flags


def kernels(flags: frozenset) -> str:
    """The fastest instruction set the convolutions use: AMX, AVX512-BF16, AVX512, AVX2 or baseline."""
    if "amx_bf16" in flags:
        return "AMX"
    if "avx512_bf16" in flags:
        return "AVX512-BF16"
    if "avx512f" in flags:
        return "AVX512"
    if "avx2" in flags:
        return "AVX2"
    return "baseline"
