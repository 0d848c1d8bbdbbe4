"""What the CPU can do, read from its flags (/proc/cpuinfo on Linux), to choose fast paths by fact, not by name.

``torch.backends.cpu.get_cpu_capability()`` reports the widest vector ISA torch was built to dispatch ("AVX512"
on a CPU with AMX-BF16 too), not whether bf16 arithmetic is native, so it cannot tell the bf16 fast path apart from
emulation (which is orders of magnitude slower); the flags can.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

NATIVE_BF16_FLAGS = ("amx_bf16", "avx512_bf16")
INT8_DOT_FLAGS = ("amx_int8", "avx512_vnni", "avx_vnni")


@lru_cache(maxsize=1)
def _cpuinfo() -> str:
    """/proc/cpuinfo's text ("" where it is not readable)."""
    try:
        return Path("/proc/cpuinfo").read_text()
    except OSError:
        return ""


def parse_cpu_flags(cpuinfo: str) -> frozenset[str]:
    """The flags of the first processor in /proc/cpuinfo text (empty when there is no ``flags`` line)."""
    for line in cpuinfo.splitlines():
        key, _, value = line.partition(":")
        if key.strip() in ("flags", "Features"):
            return frozenset(value.split())
    return frozenset()


def cpu_flags() -> frozenset[str]:
    """This machine's CPU flags (empty where /proc/cpuinfo is not readable)."""
    return parse_cpu_flags(_cpuinfo())


def has_native_bf16(flags: frozenset[str] | None = None) -> bool:
    """True when the CPU computes bf16 natively (AMX-BF16 or AVX512-BF16)."""
    return any(f in (cpu_flags() if flags is None else flags) for f in NATIVE_BF16_FLAGS)


def describe_cpu(flags: frozenset[str] | None = None) -> str:
    """One line for benchmark reports: the model name and the fast-path flags present."""
    flags = cpu_flags() if flags is None else flags
    name = next((line.partition(":")[2].strip() for line in _cpuinfo().splitlines()
                 if line.startswith("model name")), "unknown CPU")
    present = [f for f in ("avx2", "avx512f", *NATIVE_BF16_FLAGS, *INT8_DOT_FLAGS) if f in flags]
    return f"{name} ({', '.join(present) or 'no AVX2'})"
