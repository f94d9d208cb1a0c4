"""Batches beyond one device and one machine: a batch's copies split into contiguous shards, each run by one
worker on one device (local processes, or Ray tasks with a GPU each), written as one composed USD stage or one
zarr store, with the bits of the single-process run; and :class:`ShardedSimulator`, the same sharding in one
process, for results in memory."""

from .api import ShardedRun, run_sharded
from .memory import ShardedSimulator
from .plan import Shard, split
from .worker import RetriableShardError, ShardError

__all__ = ["RetriableShardError", "Shard", "ShardError", "ShardedRun", "ShardedSimulator", "run_sharded", "split"]
