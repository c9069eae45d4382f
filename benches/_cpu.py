"""CPU facts shared by the benchmark scripts: the bf16 flags they print, and the
default runtime list, which leaves out bf16 rows on CPUs that would only emulate
them (OpenVINO's bf16 hint then runs at a small fraction of its f32 speed, and
zerotouch's bf16 falls back to fp32)."""

from __future__ import annotations

from typing import Callable, Iterable


def cpu_flags() -> set[str]:
    """The flags of /proc/cpuinfo (empty when it cannot be read)."""
    try:
        with open("/proc/cpuinfo") as f:
            return set(next((line for line in f if line.startswith("flags")), "").split())
    except OSError:
        return set()


def bf16_flags() -> str:
    """The CPU's bf16-related flags, as printed in the benchmark headers."""
    flags = cpu_flags()
    if not flags:
        return "unknown"
    have = [f for f in ("avx512f", "avx512_bf16", "amx_tile", "amx_bf16") if f in flags]
    return " ".join(have) or "none"


def default_runtimes(names: Iterable[str], is_bf16: Callable[[str], bool]) -> list[str]:
    """``names``, without the bf16 ones (``is_bf16(name)``) when the CPU has neither
    AVX512-BF16 nor AMX-BF16; prints which were left out and how to time them anyway."""
    names = list(names)
    flags = cpu_flags()
    if not flags or {"avx512_bf16", "amx_bf16"} & flags:
        return names
    left = [n for n in names if is_bf16(n)]
    if left:
        print(f"no AVX512-BF16 or AMX-BF16 on this CPU: leaving out {', '.join(left)} "
              "(emulated or fp32 here; name them in --runtimes to time them anyway)\n")
    return [n for n in names if not is_bf16(n)]
