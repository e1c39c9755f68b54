"""What machine a measurement ran on: CPU identity, torch's CPU kernels, threads, load.

Timings on this project's CPUs vary up to 3x between machines of one kind, so every benchmark
prints this line (and a matmul rate measured in the same process) beside its figures.
"""

from __future__ import annotations

import os
import platform
import time
from typing import Optional

import torch


def cpu_identity(cpuinfo: str = "/proc/cpuinfo") -> str:
    """``'<model name> (family F, model M, stepping S)'`` from ``cpuinfo``, or the platform's processor."""
    fields: dict[str, str] = {}
    try:
        with open(cpuinfo) as f:
            for line in f:
                key, _, value = line.partition(":")
                key = key.strip()
                if key in ("model name", "cpu family", "model", "stepping") and key not in fields:
                    fields[key] = value.strip()
                if not line.strip() and fields:
                    break  # the first processor's block is enough
    except OSError:
        pass
    name = fields.get("model name") or platform.processor() or platform.machine() or "unknown CPU"
    ids = [f"{k.split()[-1]} {fields[k]}" for k in ("cpu family", "model", "stepping") if k in fields]
    return f"{name} ({', '.join(ids)})" if ids else name


def rss_mib(status: str = "/proc/self/status") -> float:
    """This process's resident set size now, in MiB (Linux; NaN where ``status`` has no VmRSS)."""
    try:
        with open(status) as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def matmul_rate(n: int = 2048, repeats: int = 5) -> float:
    """Best-of-``repeats`` GMAC/s of an n x n fp32 matmul on the CPU (after one warm-up)."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    best = float("inf")
    for _ in range(repeats + 1):
        t0 = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t0)
    return n**3 / best / 1e9


def machine_summary(matmul_gmacs: Optional[float] = None) -> str:
    """One line: CPU identity, torch version and CPU capability, threads, load average[, matmul]."""
    capability = torch.backends.cpu.get_cpu_capability()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    line = (f"{cpu_identity()}; torch {torch.__version__}, CPU capability {capability}; "
            f"{torch.get_num_threads()} threads of {os.cpu_count()} CPUs; load average {load:.2f}")
    if matmul_gmacs is not None:
        line += f"; 2048^2 fp32 matmul {matmul_gmacs:.0f} GMAC/s"
    return line


__all__ = ["cpu_identity", "machine_summary", "matmul_rate", "rss_mib"]
