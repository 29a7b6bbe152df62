"""Several processes for one training run: ``torchrun --nproc_per_node N -m sspe.train ...``.

Not a section of the paper (which trains on one GPU); the paper-scale schedule (DESIGN.md: about
a day per 16 models on one GPU) is shortened by data parallelism. The run is detected from the
environment variables that ``torchrun`` sets (``WORLD_SIZE``, ``RANK``, ``LOCAL_RANK``,
``MASTER_ADDR``, ``MASTER_PORT``); NCCL joins GPU processes and Gloo CPU ones. Only rank 0
writes files; every rank takes part in the per-step reductions, so that they all stop at the same
step (a non-finite loss or a signal on one rank stops all of them).
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

__all__ = ["DistInfo", "from_env", "init", "resolve_device", "all_reduce", "gather_objects", "barrier",
           "shutdown", "parameter_digest"]


@dataclass(frozen=True)
class DistInfo:
    """This process's place in the run (``world_size`` 1 and ``backend`` None without torchrun)."""

    rank: int = 0
    local_rank: int = 0
    world_size: int = 1
    local_world_size: int = 1
    backend: str | None = None

    @property
    def is_main(self) -> bool:
        """Whether this process writes the run's files (rank 0)."""
        return self.rank == 0

    @property
    def active(self) -> bool:
        """Whether a process group joins several processes."""
        return self.world_size > 1


def _env_int(name: str, default: int) -> int:
    value = os.environ.get(name, "")
    try:
        return int(value) if value.strip() else default
    except ValueError:
        raise ValueError(f"expected the environment variable {name} an integer, got {value!r}") from None


def from_env() -> DistInfo:
    """Rank, local rank and world size from torchrun's environment variables (defaults 0, 0, 1)."""
    world = _env_int("WORLD_SIZE", 1)
    rank, local = _env_int("RANK", 0), _env_int("LOCAL_RANK", 0)
    local_world = _env_int("LOCAL_WORLD_SIZE", world)
    if world < 1 or not 0 <= rank < world or not 0 <= local < max(local_world, 1):
        raise ValueError(f"inconsistent torchrun environment: RANK={rank}, LOCAL_RANK={local}, "
                         f"WORLD_SIZE={world}, LOCAL_WORLD_SIZE={local_world}")
    return DistInfo(rank, local, world, local_world)


def init(use_cuda: bool) -> DistInfo:
    """Join the process group of a torchrun launch (no-op for a single process).

    Args:
        use_cuda: the run trains on CUDA (NCCL backend, one GPU per local rank); else Gloo.
    """
    info = from_env()
    if not info.active:
        return info
    backend = "nccl" if use_cuda else "gloo"
    if use_cuda:
        torch.cuda.set_device(info.local_rank)
    if not dist.is_initialized():
        dist.init_process_group(backend=backend, init_method="env://")
    return DistInfo(info.rank, info.local_rank, info.world_size, info.local_world_size, backend)


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """``auto`` -> CUDA (this process's GPU, ``local_rank``) when available, else CPU; ``cuda``
    without a GPU is an error."""
    if name not in ("auto", "cpu", "cuda"):
        raise ValueError(f"expected a device 'auto', 'cpu' or 'cuda', got {name!r}")
    if name == "cuda" or (name == "auto" and torch.cuda.is_available()):
        if not torch.cuda.is_available():
            raise ValueError("--device cuda: no CUDA device is available; use --device cpu or auto")
        return torch.device("cuda", local_rank)
    return torch.device("cpu")


def all_reduce(tensor: torch.Tensor, info: DistInfo, op: str = "sum") -> torch.Tensor:
    """In-place all-reduce of ``tensor`` over the run (``"sum"`` or ``"max"``); identity alone."""
    if info.active:
        dist.all_reduce(tensor, op=dist.ReduceOp.SUM if op == "sum" else dist.ReduceOp.MAX)
    return tensor


def gather_objects(obj, info: DistInfo) -> list:
    """Every rank's ``obj`` (picklable), in rank order, on every rank."""
    if not info.active:
        return [obj]
    out = [None] * info.world_size
    dist.all_gather_object(out, obj)
    return out


def barrier(info: DistInfo) -> None:
    """Wait for every rank."""
    if info.active:
        dist.barrier()


def shutdown(info: DistInfo) -> None:
    """Leave the process group."""
    if info.active and dist.is_initialized():
        dist.destroy_process_group()


def parameter_digest(model: torch.nn.Module) -> str:
    """sha256 of the model's parameters (names, shapes and exact bytes), to compare ranks."""
    digest = hashlib.sha256()
    for name, p in model.named_parameters():
        digest.update(name.encode())
        digest.update(str(tuple(p.shape)).encode())
        digest.update(p.detach().float().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()
