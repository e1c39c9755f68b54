"""Runtime choices shared by training, evaluation, the demo and the scripts.

* :func:`resolve_device`: ``auto`` / ``cpu`` / ``cuda`` / ``cuda:N`` to a device, with one-line
  errors that name the option;
* :func:`autocast_dtype`, :func:`autocast`: the ``none`` / ``bf16`` / ``fp16`` precision keys;
* :func:`newest_checkpoint`: the newest ``<runs>/*/checkpoints/last.pt``;
* :func:`flush_denormals`: process-wide CPU float settings.

Denormal floats (|x| < 1.2e-38) take a slow microcode path on x86 CPUs, 10-100x slower per
operation. A network's activations and gradients drift into that range as it trains: measured on
this project's 2-core CPU at 2 threads, one training step of the tiny preset took 1.1-1.2 s with
freshly initialised weights and 2.4-2.5 s with the weights of a 450-step ``python train.py`` run.

The flush-to-zero flags live in each thread's MXCSR register, and ``torch.set_flush_denormal``
sets only the calling thread's. PyTorch's CPU kernels run on its OpenMP threads, which keep their
own flags: flushing the main thread alone left that trained step at 2.4 s (1.3 s with every
thread flushed), and a 3x3 convolution of denormal inputs at 6.1 s (0.08 s). So
:func:`flush_denormals` also runs the setting on each thread of the OpenMP team that PyTorch's
parallel regions use (libgomp's ``GOMP_parallel``, the runtime of the Linux wheels); where that
runtime is not found it flushes the calling thread only. Threads created later inherit the
creating thread's flags. Flushing changes results only below 1.2e-38 and is as deterministic as
not flushing. GPUs flush in their own kernels; the setting is CPU-only.
"""

from __future__ import annotations

import contextlib
import ctypes
import glob
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Optional, Union

import torch

from ppmstereo.errors import UserError

from ppmstereo.spec.choices import AMP_MODES  # noqa: E402,F401  (one table of every config choice)
_AMP_DTYPES = {"none": None, "bf16": torch.bfloat16, "fp16": torch.float16}


def resolve_device(name: str, local_rank: int = 0, option: str = "device") -> torch.device:
    """``auto`` -> this process's GPU (``cuda:<local_rank>``) when CUDA is available, else the CPU;
    ``cuda`` -> ``cuda:<local_rank>``; ``cpu`` and ``cuda:N`` as given.

    Raises:
        UserError: naming ``option`` (e.g. ``train.device``, ``--device``) for a name that is not a
            device, or CUDA asked for where there is none.
    """
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        device = torch.device(name)
    except RuntimeError:
        raise UserError(f"{option}={name!r} is not a device; expected auto, cpu, cuda or cuda:N") from None
    if device.type not in ("cpu", "cuda"):
        raise UserError(f"{option}={name!r}: expected auto, cpu, cuda or cuda:N")
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise UserError(f"{option}={name} but CUDA is not available; use {option}=cpu")
        if device.index is None:
            device = torch.device("cuda", local_rank)
    return device


def computes_on_cpu(name: str) -> bool:
    """Will a device option (``auto``, ``cpu``, ``cuda[:N]``) compute on the CPU? For CPU-only
    settings (denormal flushing); never raises (:func:`resolve_device` reports bad names)."""
    return name == "cpu" or (name == "auto" and not torch.cuda.is_available())


def autocast_dtype(amp: str, option: str = "amp") -> Optional[torch.dtype]:
    """The autocast dtype of a precision key: ``none`` -> None (fp32), ``bf16``, ``fp16``."""
    if amp not in _AMP_DTYPES:
        raise UserError(f"{option} must be one of {AMP_MODES}, got {amp!r}")
    return _AMP_DTYPES[amp]


def autocast(device: torch.device, amp: str, option: str = "amp") -> contextlib.AbstractContextManager:
    """The autocast context of precision ``amp`` on ``device`` (a no-op for ``none``).

    fp16 autocast is CUDA-only here (its CPU kernels are incomplete and need a grad scaler).
    """
    dtype = autocast_dtype(amp, option)
    if dtype is None:
        return contextlib.nullcontext()
    if dtype is torch.float16 and device.type != "cuda":
        raise UserError(f"{option}=fp16 needs a CUDA device; use bf16 or none on CPU")
    return torch.autocast(device_type=device.type, dtype=dtype)


def set_tf32(device: torch.device, enabled: bool) -> bool:
    """TF32 for fp32 matmuls on CUDA, as the release's ``set_float32_matmul_precision("high")``.

    On CUDA sets ``torch.backends.cuda.matmul.allow_tf32`` (cuDNN convolutions use TF32 by
    PyTorch's default either way). A no-op on other devices: on a CPU, "high" precision may let
    oneDNN compute fp32 matmuls in bf16, which is not what the key asks for. Returns whether
    TF32 matmuls are now on for ``device``.
    """
    if device.type != "cuda":
        return False
    torch.backends.cuda.matmul.allow_tf32 = bool(enabled)
    return bool(enabled)


def newest_checkpoint(runs_dir: Union[str, Path] = "runs", hint: str = "or pass checkpoint=PATH") -> Path:
    """The newest ``<runs_dir>/*/checkpoints/last.pt`` by modification time.

    Raises:
        UserError: naming the folder (and ``hint``, how to name a checkpoint instead) when there is none.
    """
    runs_dir = Path(runs_dir)
    found = sorted(runs_dir.glob("*/checkpoints/last.pt"), key=lambda p: p.stat().st_mtime)
    if not found:
        raise UserError(f"no checkpoint found under {runs_dir}/*/checkpoints/last.pt; run train.py first {hint}")
    return found[-1]

_depth = 0  # open flush_denormals blocks that turned flushing on (PyTorch has no getter)
_GOMP: Any = None  # libgomp handle, False once known to be absent
_CALLBACK = ctypes.CFUNCTYPE(None, ctypes.c_void_p)


def _libgomp() -> Optional[ctypes.CDLL]:
    """The OpenMP runtime PyTorch's CPU kernels run on, or None (not libgomp, or not found)."""
    global _GOMP
    if _GOMP is None:
        _GOMP = False
        if "OpenMP" in torch.__config__.parallel_info():
            lib_dir = os.path.join(os.path.dirname(torch.__file__), "lib")
            for name in sorted(glob.glob(os.path.join(lib_dir, "libgomp*"))) + ["libgomp.so.1"]:
                try:
                    lib = ctypes.CDLL(name)
                    lib.GOMP_parallel.argtypes = [_CALLBACK, ctypes.c_void_p, ctypes.c_uint, ctypes.c_uint]
                except (OSError, AttributeError):
                    continue
                _GOMP = lib
                break
    return _GOMP or None


def _set_every_thread(on: bool) -> bool:
    """``torch.set_flush_denormal(on)`` on this thread and on each of PyTorch's OpenMP threads.

    Returns what PyTorch returns (False: the CPU cannot flush).
    """
    ok = torch.set_flush_denormal(on)
    lib = _libgomp()
    if ok and lib is not None and torch.get_num_threads() > 1:
        # Each team thread calls back into Python (ctypes takes the GIL there; this thread released
        # it for the foreign call), so the team runs the setting one thread at a time.
        callback = _CALLBACK(lambda _: torch.set_flush_denormal(on))
        lib.GOMP_parallel(callback, None, torch.get_num_threads(), 0)
    return ok


@contextmanager
def flush_denormals(enabled: bool = True) -> Iterator[bool]:
    """Flush CPU denormals to zero inside the block, on every compute thread (PyTorch's default,
    off, is restored after).

    Yields whether flushing is in effect (False when disabled or unsupported by the CPU).
    """
    global _depth
    active = bool(enabled) and (_depth > 0 or _set_every_thread(True))
    _depth += int(active)
    try:
        yield active
    finally:
        _depth -= int(active)
        if active and _depth == 0:  # a nested block (evaluation inside a run) keeps the outer's
            _set_every_thread(False)


__all__ = ["AMP_MODES", "autocast", "autocast_dtype", "computes_on_cpu", "flush_denormals", "newest_checkpoint", "resolve_device"]
