"""Process-group setup for ``torchrun`` and a deterministic, resumable sharded sampler.

``torchrun`` (single- or multi-node, any rendezvous) sets ``RANK``, ``WORLD_SIZE`` and
``LOCAL_RANK``; without them the run is a single process. The sampler replaces
``DistributedSampler``: its order is a pure function of ``(seed, epoch)`` and it can start
part-way through an epoch, which is what exact resume needs.
"""

from __future__ import annotations

import contextlib
import datetime
import hashlib
import os
import secrets
from pathlib import Path
from dataclasses import dataclass
from typing import Any, Iterator, Optional

import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import Sampler

from ppmstereo.errors import UserError
from ppmstereo.runtime import resolve_device


@dataclass(frozen=True)
class DistInfo:
    """Where this process sits in the job."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def init_distributed(device: str = "auto", backend: str = "auto", timeout_minutes: float = 30.0) -> DistInfo:
    """Join the ``torchrun`` process group if the environment defines one.

    Args:
        device: ``train.device`` (auto | cpu | cuda).
        backend: ``train.ddp_backend``; ``auto`` is NCCL on GPU and gloo on CPU.
        timeout_minutes: ``train.dist_timeout_minutes``: how long a collective waits for a rank
            before the job fails (NCCL's watchdog, gloo's timeout).
    """
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    dev = resolve_device(device, local_rank, option="train.device")
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    if world_size > 1 and not dist.is_initialized():
        if backend == "auto":
            backend = "nccl" if dev.type == "cuda" else "gloo"
        dist.init_process_group(backend=backend, timeout=datetime.timedelta(minutes=timeout_minutes))
    return DistInfo(rank=rank, world_size=world_size, local_rank=local_rank, device=dev)


def cleanup_distributed() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()


def barrier(info: DistInfo) -> None:
    """Wait for every rank (a no-op for a single process)."""
    if info.enabled and dist.is_initialized():
        if info.device.type == "cuda":
            dist.barrier(device_ids=[info.device.index])
        else:
            dist.barrier()


@contextlib.contextmanager
def main_process_first(info: DistInfo) -> Iterator[None]:
    """Run the body on rank 0 first and on the other ranks once it is done (or failed), so that
    work that caches its result (the Dynamic Replica index) is done once, not once per rank."""
    if info.enabled and not info.is_main:
        barrier(info)
    try:
        yield
    finally:
        if info.enabled and info.is_main:
            barrier(info)


def any_true(flag: bool, info: DistInfo) -> bool:
    """True on every rank if ``flag`` is true on any rank (keeps ranks' control flow in step)."""
    if not info.enabled:
        return flag
    t = torch.tensor([1.0 if flag else 0.0], device=info.device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item() > 0)


def check_shared_dir(run_dir: Path, info: DistInfo) -> None:
    """Fail fast unless every rank sees the same ``run_dir`` (resume needs one shared directory).

    Rank 0 writes a random nonce into ``run_dir/.shared-check``; every rank must read it back.
    On node-local disks the other nodes read nothing (or an old nonce), and each rank would
    otherwise decide on its own whether to resume, after DDP broadcast the initial weights.
    """
    if not info.enabled:
        return
    nonce = secrets.token_hex(8) if info.is_main else ""
    probe = run_dir / ".shared-check"
    if info.is_main:
        probe.write_text(nonce)
    nonce = gather_objects(nonce, info)[0]
    barrier(info)
    try:
        seen = probe.read_text()
    except OSError:
        seen = ""
    blind = [r for r, ok in enumerate(gather_objects(seen == nonce, info)) if not ok]
    if blind:
        raise UserError(
            f"run.dir {run_dir.parent} is not shared by every rank: rank(s) {blind} cannot read what rank 0 "
            "wrote there; put run.dir on a file system all nodes mount (resume reads checkpoints/last.pt)"
        )


def mean_over_ranks(values: dict[str, float], info: DistInfo) -> dict[str, float]:
    """Average scalar metrics over ranks (identical keys on every rank)."""
    if not info.enabled or not values:
        return dict(values)
    keys = sorted(values)
    t = torch.tensor([float(values[k]) for k in keys], dtype=torch.float64, device=info.device)
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    t /= info.world_size
    return dict(zip(keys, t.tolist()))


def gather_objects(obj: Any, info: DistInfo) -> list[Any]:
    """Every rank's ``obj``, in rank order, on every rank."""
    if not info.enabled:
        return [obj]
    out: list[Any] = [None] * info.world_size
    dist.all_gather_object(out, obj)
    return out


def parameter_digest(model: nn.Module) -> str:
    """SHA-1 of every parameter and buffer, bit for bit (replica consistency checks)."""
    h = hashlib.sha1()
    for name, tensor in sorted(model.state_dict().items()):
        h.update(name.encode())
        h.update(tensor.detach().cpu().contiguous().view(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def check_replicas_in_sync(model: nn.Module, info: DistInfo) -> str:
    """Raise if the DDP replicas' weights differ; returns the (shared) digest."""
    digests = gather_objects(parameter_digest(model), info)
    if len(set(digests)) != 1:
        raise RuntimeError(f"DDP replicas diverged: parameter digests per rank {digests}")
    return digests[0]


class ResumableShardSampler(Sampler[int]):
    """Deterministic shuffled sharding with a start offset, in optimizer steps of micro-batches.

    Epoch ``e``'s order is ``randperm(n)`` under ``seed + e``, padded (by wrapping) to a multiple
    of the virtual world size ``world_size * accumulate``; virtual rank ``v`` takes every
    ``(world_size * accumulate)``-th index starting at ``v``, like ``DistributedSampler``. Rank
    ``r`` reads virtual ranks ``r * accumulate + m`` for ``m < accumulate``, interleaved per step:
    step ``s`` is micro-batch ``m = 0 .. accumulate - 1``, each the ``s``-th ``batch_size`` clips of
    virtual rank ``r * accumulate + m``. So one process accumulating ``A`` micro-batches reads, in
    each step, exactly the clips that ``A`` ranks without accumulation read (the gradient
    accumulation contract, docs/training.md). Only whole steps are yielded.
    ``set_epoch(e, start)`` makes the next iteration skip the first ``start`` indices.
    """

    def __init__(
        self, num_samples: int, rank: int = 0, world_size: int = 1, seed: int = 0,
        shuffle: bool = True, accumulate: int = 1, batch_size: int = 1,
    ) -> None:
        if num_samples < 1:
            raise ValueError("cannot sample from an empty dataset")
        if accumulate < 1 or batch_size < 1:
            raise ValueError(f"accumulate and batch_size must be >= 1, got {accumulate} and {batch_size}")
        self.num_samples, self.rank, self.world_size = num_samples, rank, world_size
        self.seed, self.shuffle = seed, shuffle
        self.accumulate, self.batch_size = accumulate, batch_size
        self.epoch, self.start = 0, 0
        self.per_rank = -(-num_samples // (world_size * accumulate))  # per virtual rank, ceil
        self.steps_per_epoch = self.per_rank // batch_size

    def set_epoch(self, epoch: int, start: int = 0) -> None:
        self.epoch, self.start = epoch, start

    def shard(self, epoch: int) -> list[int]:
        """This rank's full index list for ``epoch``, step by step, micro-batch by micro-batch."""
        if self.shuffle:
            g = torch.Generator().manual_seed(self.seed + epoch)
            order = torch.randperm(self.num_samples, generator=g).tolist()
        else:
            order = list(range(self.num_samples))
        virtual = self.world_size * self.accumulate
        total = self.per_rank * virtual
        order = (order * (-(-total // len(order))))[:total]
        first = self.rank * self.accumulate
        shards = [order[v::virtual] for v in range(first, first + self.accumulate)]
        b = self.batch_size
        return [i for s in range(self.steps_per_epoch) for shard in shards for i in shard[s * b:(s + 1) * b]]

    def __iter__(self) -> Iterator[int]:
        return iter(self.shard(self.epoch)[self.start :])

    def __len__(self) -> int:
        return self.steps_per_epoch * self.batch_size * self.accumulate - self.start


def wrap_ddp(model: nn.Module, info: DistInfo, find_unused_parameters: bool = False) -> nn.Module:
    """Wrap in DistributedDataParallel when running with more than one process."""
    if not info.enabled:
        return model
    device_ids: Optional[list[int]] = [info.device.index] if info.device.type == "cuda" else None
    return nn.parallel.DistributedDataParallel(
        model, device_ids=device_ids, find_unused_parameters=find_unused_parameters
    )
