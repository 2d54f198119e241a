"""Data-parallel training under ``torchrun``: process group set-up, device choice, gradient all-reduce.

``torchrun --nproc_per_node N -m tilegen_mi train ...`` starts N processes with ``WORLD_SIZE``, ``RANK``
and ``LOCAL_RANK`` set; each draws its own batch, gradients are averaged with all-reduce (gloo on CPU, nccl
on GPU) and rank 0 writes the run folder. Without ``WORLD_SIZE`` (or with 1) everything is a no-op.
"""
from __future__ import annotations

import os

__all__ = ["setup", "resolve_device", "allreduce_grads", "broadcast_params"]


def setup() -> tuple[int, int]:
    """Join the torchrun process group (once) and return ``(rank, world_size)``; ``(0, 1)`` alone."""
    ws = int(os.environ.get("WORLD_SIZE", "1"))
    if ws <= 1:
        return 0, 1
    import torch
    import torch.distributed as dist

    if not dist.is_initialized():
        if torch.cuda.is_available():
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return dist.get_rank(), dist.get_world_size()


def resolve_device(name=None):
    """``auto``/None -> this process's CUDA device when available, else CPU; anything else is passed to
    ``torch.device``."""
    import torch

    if name in (None, "auto"):
        if torch.cuda.is_available():
            return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
        return torch.device("cpu")
    return torch.device(name)


def allreduce_grads(module, world: int) -> None:
    """Average the gradients of ``module`` over all processes."""
    if world <= 1:
        return
    import torch.distributed as dist

    for p in module.parameters():
        if p.grad is not None:
            dist.all_reduce(p.grad)
            p.grad /= world


def broadcast_params(module, world: int) -> None:
    """Copy rank 0's parameters and buffers of ``module`` to every process."""
    if world <= 1:
        return
    import torch.distributed as dist

    for t in list(module.parameters()) + list(module.buffers()):
        dist.broadcast(t.data, 0)
