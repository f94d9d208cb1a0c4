"""Shards on the devices of one host without Ray: one worker process (spawned, so each has its own Warp and
CUDA context) per entry of the device list, each running one shard at a time; a worker that dies or fails for a
reason retrying may fix is started again on its shard, which resumes from its checkpoint.

Each worker reports through a pipe of its own, written synchronously: a worker killed in the middle of a message
spoils only its own pipe (read as its death). One ``multiprocessing.Queue`` shared by the workers would not do:
its writers share a lock, and a worker killed while its feeder thread held it left every other worker blocked at
exit for ever.
"""

from __future__ import annotations

import collections
import dataclasses
from multiprocessing import connection

from cloth_warp.errors import ClothWarpError, SimulationError

from .worker import RetriableShardError, ShardError, run_shard


def _child(job, pipe, verbose: bool):
    import warp as wp

    wp.config.log_level = wp.LOG_INFO if verbose else wp.LOG_ERROR
    index = job.shard.index
    try:
        result = run_shard(job, report=lambda i, frame: pipe.send(("progress", i, frame)))
        pipe.send(("done", index, result))
    except ClothWarpError as err:
        pipe.send(("fatal", index, f"{type(err).__name__}\n{err}"))
    except BaseException as err:  # noqa: BLE001 - reported to the parent, which retries
        pipe.send(("retry", index, str(err)))
    finally:
        pipe.close()


@dataclasses.dataclass
class _Worker:
    process: object
    job: object
    pipe: object
    """The reading end of the worker's pipe."""
    outcome: tuple | None = None
    """(kind, payload) of its last message but progress: ``done``, ``fatal`` or ``retry``."""


class LocalRunner:
    """Runs shard jobs on worker processes, one per entry of ``devices`` (a device may appear more than once)."""

    def __init__(self, devices: list[str], *, max_retries: int = 3, report=None, verbose: bool = False):
        import multiprocessing

        self.devices = list(devices)
        self.max_retries = int(max_retries)
        self.report = report
        self.verbose = verbose
        self.ctx = multiprocessing.get_context("spawn")
        self.attempts: dict[int, int] = collections.Counter()

    def run(self, jobs) -> list[dict]:
        """Results of every job in order; raises the first final error after the running shards have ended."""
        pending = collections.deque(jobs)
        running: dict[int, _Worker] = {}
        results, failure = {}, None
        try:
            while running or (pending and failure is None):
                while failure is None and pending and len(running) < len(self.devices):
                    slot = next(s for s in range(len(self.devices)) if s not in running)
                    running[slot] = self._start(dataclasses.replace(pending.popleft(), device=self.devices[slot]))
                connection.wait([w.pipe for w in running.values()], timeout=1.0)
                for slot, worker in list(running.items()):
                    if self._receive(worker):
                        del running[slot]
                        failure = self._ended(worker, results, failure, pending)
        finally:
            for worker in running.values():
                worker.process.terminate()
                worker.process.join()
                worker.pipe.close()
        if failure is not None:
            raise failure
        return [results[job.shard.index] for job in jobs]

    def _start(self, job) -> _Worker:
        self.attempts[job.shard.index] += 1
        reader, writer = self.ctx.Pipe(duplex=False)
        process = self.ctx.Process(target=_child, args=(job, writer, self.verbose), daemon=True)
        process.start()
        writer.close()  # the worker's copy is the only one left: its exit ends the pipe
        return _Worker(process, job, reader)

    def _receive(self, worker: _Worker) -> bool:
        """Handles the messages the worker has sent; True once it has ended (its pipe closed)."""
        try:
            while worker.pipe.poll():
                kind, index, payload = worker.pipe.recv()
                if kind == "progress":
                    if self.report is not None:
                        self.report(index, payload)
                else:
                    worker.outcome = (kind, payload)
        except Exception:  # noqa: BLE001 - EOF, or a message cut short by the worker's death
            worker.process.join()
            worker.pipe.close()
            return True
        return False

    def _ended(self, worker: _Worker, results, failure, pending):
        job, index = worker.job, worker.job.shard.index
        kind, payload = worker.outcome or ("died", None)
        if kind == "done":
            results[index] = payload
            return failure
        if kind == "fatal":
            name, message = payload.split("\n", 1)
            error = SimulationError(message) if name == "SimulationError" else ShardError(message)
            return failure if failure is not None else error
        if kind == "retry":
            reason = payload
        else:
            reason = f"{job.shard.describe()}: its worker died (exit status {worker.process.exitcode})"
        if self.attempts[index] <= self.max_retries:
            pending.appendleft(job)
            return failure
        error = RetriableShardError(f"{reason} (after {self.attempts[index]} attempts)")
        return failure if failure is not None else error
