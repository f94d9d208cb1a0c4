"""Shards on the devices of one host without Ray: one worker process (spawned, so each has its own Warp and
CUDA context) per entry of the device list, each running one shard at a time; a worker that dies or fails for a
reason retrying may fix is started again on its shard, which resumes from its checkpoint."""

from __future__ import annotations

import collections
import dataclasses
import queue as queue_module

from cloth_warp.errors import ClothWarpError

from .worker import RetriableShardError, ShardError, run_shard


def _child(job, messages, verbose: bool):
    import warp as wp

    wp.config.log_level = wp.LOG_INFO if verbose else wp.LOG_ERROR
    index = job.shard.index
    try:
        result = run_shard(job, report=lambda i, frame: messages.put(("progress", i, frame)))
        messages.put(("done", index, result))
    except ClothWarpError as err:
        messages.put(("fatal", index, f"{type(err).__name__}\n{err}"))
    except BaseException as err:  # noqa: BLE001 - reported to the parent, which retries
        messages.put(("retry", index, str(err)))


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
        messages = self.ctx.Queue()
        pending = collections.deque(jobs)
        running: dict[int, tuple] = {}
        results, errors, failure = {}, {}, None
        try:
            while running or (pending and failure is None):
                while failure is None and pending and len(running) < len(self.devices):
                    slot = next(s for s in range(len(self.devices)) if s not in running)
                    job = dataclasses.replace(pending.popleft(), device=self.devices[slot])
                    self.attempts[job.shard.index] += 1
                    process = self.ctx.Process(target=_child, args=(job, messages, self.verbose), daemon=True)
                    process.start()
                    running[slot] = (process, job)
                failure = self._drain(messages, results, errors, failure, timeout=0.05)
                for slot, (process, job) in list(running.items()):
                    if process.is_alive():
                        continue
                    process.join()
                    failure = self._drain(messages, results, errors, failure, timeout=0.2, until=job.shard.index)
                    del running[slot]
                    failure = self._ended(job, process.exitcode, results, errors, failure, pending)
        finally:
            for process, _ in running.values():
                process.terminate()
                process.join()
        if failure is not None:
            raise failure
        return [results[job.shard.index] for job in jobs]

    def _ended(self, job, exitcode, results, errors, failure, pending):
        index = job.shard.index
        if index in results or isinstance(errors.get(index), ClothWarpError):
            return failure if failure is not None or index in results else errors[index]
        reason = errors.pop(index, None) or f"{job.shard.describe()}: its worker died (exit status {exitcode})"
        if self.attempts[index] <= self.max_retries:
            pending.appendleft(job)
            return failure
        error = RetriableShardError(f"{reason} (after {self.attempts[index]} attempts)")
        return failure if failure is not None else error

    def _drain(self, messages, results, errors, failure, *, timeout: float, until: int | None = None):
        """Handles the workers' messages; with ``until``, waits (up to ``timeout``) for that shard's last one."""
        while True:
            try:
                kind, index, payload = messages.get(timeout=timeout)
            except queue_module.Empty:
                return failure
            if kind == "progress":
                if self.report is not None:
                    self.report(index, payload)
                continue
            if kind == "done":
                results[index] = payload
            elif kind == "fatal":
                name, message = payload.split("\n", 1)
                from cloth_warp.errors import SimulationError

                errors[index] = SimulationError(message) if name == "SimulationError" else ShardError(message)
            else:
                errors[index] = payload
            if until is not None and index == until:
                return failure
