"""Data-parallel training under `torchrun`: one process per rank, `torch.distributed` and DDP underneath.

    torchrun --standalone --nproc_per_node 2 -m train.cli --data D --out RUN --batch 8      # one node
    torchrun --nnodes 2 --node_rank R --rdzv_backend c10d --rdzv_endpoint HOST:29500 \\
        --nproc_per_node 4 -m train.cli --data D --out RUN --device cuda                    # many nodes

- `--batch` is per rank; the effective batch is batch x world size.
- Sharding: every rank draws the same batch of batch x world-size window indices from the shared,
  seeded generator and takes its own contiguous slice, so a run on W ranks with batch B sees exactly the
  batches of one process with batch W x B, and (gradients averaged by DDP, one Adam step on identical
  weights everywhere) computes the same updates up to floating-point reduction order.
- The learning rate is used as given, not scaled with the world size: pass a larger --lr yourself if
  you grow the effective batch (Adam's step does not grow with the batch as SGD's linear rule assumes).
- Rank 0 alone writes the checkpoint, metrics.json and the Rerun recording; every rank validates (the
  same numbers: the weights are the same) so that they stay in step. The run directory must be on a
  file system every rank sees, for --resume.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import torch
import torch.distributed as dist


@dataclass(frozen=True)
class World:
    rank: int = 0
    size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.size > 1


def init_world(device: str) -> World:
    """The world torchrun describes in the environment (WORLD_SIZE, RANK, LOCAL_RANK), its process group
    started (gloo on CPU, nccl on CUDA); a single process without torchrun."""
    size = int(os.environ.get("WORLD_SIZE", "1"))
    if size <= 1:
        return World()
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device == "cuda" else "gloo")
    return World(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


def close_world(world: World) -> None:
    if world.distributed and dist.is_initialized():
        dist.destroy_process_group()


def device_for(device: str, world: World) -> torch.device:
    if device == "cuda":
        if not torch.cuda.is_available():
            raise ValueError("--device cuda: no CUDA device is available (use --device cpu)")
        return torch.device("cuda", world.local_rank % torch.cuda.device_count())
    return torch.device("cpu")


def shard(indices: np.ndarray, world: World) -> np.ndarray:
    """This rank's contiguous slice of the global batch (batch x world size indices)."""
    per_rank = len(indices) // world.size
    return indices[world.rank * per_rank:(world.rank + 1) * per_rank]


def mean_over_ranks(values: torch.Tensor, world: World) -> torch.Tensor:
    """The mean of a (small) tensor over the ranks; the tensor itself in one process."""
    if not world.distributed:
        return values
    values = values.clone()
    dist.all_reduce(values)
    return values / world.size


def barrier(world: World) -> None:
    if world.distributed:
        dist.barrier()


def wrap(model: torch.nn.Module, world: World, device: torch.device) -> torch.nn.Module:
    """DDP around a model with parameters in a distributed run; the model itself otherwise."""
    if not world.distributed or not any(p.requires_grad for p in model.parameters()):
        return model
    ids = [device.index] if device.type == "cuda" else None
    return torch.nn.parallel.DistributedDataParallel(model, device_ids=ids)
