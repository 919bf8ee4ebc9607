"""What machine a benchmark ran on: the CPU's model, the vector extensions that decide how fast
this project's kernels run, the CPUs this process may use, and the torch build.

The machines this project is measured on are not all alike: the "2-core machine" has been a CPU
with AMX (``--amp-bf16 auto`` turned the bfloat16 CNN on in the profiles of 2026-12-17) and, on a
later session of that day, an AMD EPYC with AVX2 only, where the training loop ran about a
quarter slower. Every ``scripts/bench_*.py`` prints :func:`describe` with its figures, and
``bench_learning.py --json`` keeps :func:`record`, so a figure says which CPU gave it.

    python -m agent.machine        # the line the benchmarks print
"""

from __future__ import annotations

import os
import platform

# the extensions that change which code paths oneDNN, torch and agent/gru_kernel.c take, in the
# order they are listed (Linux /proc/cpuinfo flag names)
ISA_FLAGS = ("avx2", "fma", "avx512f", "avx512_bf16", "avx512_vnni", "amx_bf16", "amx_tile")

CPUINFO = "/proc/cpuinfo"


def _cpuinfo_lines(path: str = CPUINFO) -> list[str]:
    try:
        with open(path) as f:
            return f.readlines()
    except OSError:
        return []


def cpu_flags_line(path: str = CPUINFO) -> str:
    """The first ``flags`` (x86) or ``Features`` (Arm) line of /proc/cpuinfo, as it is; "" where
    there is none."""
    return next((line for line in _cpuinfo_lines(path) if line.startswith(("flags", "Features"))), "")


def cpu_flags(path: str = CPUINFO) -> frozenset[str]:
    """The CPU's feature flags (empty where /proc/cpuinfo is unreadable)."""
    _, _, flags = cpu_flags_line(path).partition(":")
    return frozenset(flags.split())


def has_amx_bf16(path: str = CPUINFO) -> bool:
    """Whether the CPU has AMX bfloat16 tiles, where the encoder's bfloat16 convolutions run on
    the matrix units."""
    return "amx_bf16" in cpu_flags(path)


def cpu_model(path: str = CPUINFO) -> str:
    """The CPU's model name (x86 ``model name``; else ``Hardware``/``CPU part`` or
    ``platform.processor()``); "unknown" where none is told."""
    for key in ("model name", "Hardware", "CPU part"):
        for line in _cpuinfo_lines(path):
            name, sep, value = line.partition(":")
            if sep and name.strip() == key and value.strip():
                return " ".join(value.split())
    return platform.processor() or platform.machine() or "unknown"


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity), else ``os.cpu_count()``."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def record(path: str = CPUINFO) -> dict:
    """The machine as a JSON-ready dict: cpu, isa (the :data:`ISA_FLAGS` it has), cpus, torch."""
    import torch

    flags = cpu_flags(path)
    return {"cpu": cpu_model(path), "isa": [f for f in ISA_FLAGS if f in flags], "cpus": usable_cpus(),
            "torch": str(torch.__version__)}  # a plain str: checkpoints load with weights_only


def describe(path: str = CPUINFO) -> str:
    """One line: ``machine: <model>, <n> CPUs, <extensions> (none of <the rest>), torch <version>``."""
    r = record(path)
    flags = cpu_flags(path)
    missing = [f for f in ISA_FLAGS if f not in flags]
    isa = "+".join(r["isa"]) if r["isa"] else "no listed vector extension"
    if flags and missing:
        isa += f" (no {', '.join(missing)})"
    elif not flags:
        isa = "extensions unknown"
    return f"machine: {r['cpu']}, {r['cpus']} CPUs, {isa}, torch {r['torch']}"


if __name__ == "__main__":
    print(describe())
