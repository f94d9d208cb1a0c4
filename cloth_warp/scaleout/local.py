"""Shards on the devices of one host without Ray: one worker process (spawned, so each has its own Warp and
CUDA context) per entry of the device list, each running one shard at a time; a worker that dies or fails for a
reason retrying may fix is started again on its shard, which resumes from its checkpoint.

Each worker reports through a pipe of its own, written synchronously: a worker killed in the middle of a message
spoils only its own pipe (read as its death). One ``multiprocessing.Queue`` shared by the workers would not do:
its writers share a lock, and a worker killed while its feeder thread held it left every other worker blocked at
exit for ever.

Stopping: an interruption of the parent (Ctrl-C, SIGTERM) or a shard's final error stops the running workers with
SIGINT (a terminal's Ctrl-C reaches them itself), which each takes once: it ends its current frame, keeps its frames
so far as its partial layer (or its chunks of the store) and exits; shards not started yet never start. The parent
sends it again each second until the worker has ended, since a worker starts with both signals ignored (set so
while the parent starts it: the signal mask held then reached the second worker of a run but not the first, and a
SIGINT in the middle of a worker's imports printed a KeyboardInterrupt traceback) and takes them from when its shard
runs. The
parent waits for them (``STOP_WAIT`` at most) and terminates only those still running then: a worker terminated in
the middle of its run leaves its output unfinished and its semaphores to the resource tracker ("leaked semaphore
objects").
"""

from __future__ import annotations

import collections
import dataclasses
import math
import multiprocessing
import os
import signal
import sys
import threading
import time
from multiprocessing import connection

import warp as wp

from cloth_warp.errors import ClothWarpError, SimulationError

from .worker import MAIN_GUARD_EXIT, MAIN_GUARD_MESSAGE, RetriableShardError, ShardError, run_shard

# Seconds the parent waits for stopped workers to keep their frames before it terminates them.
STOP_WAIT = 120.0


_STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}


class ShardInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM in a worker: the shard stops after its frame and keeps its frames so far."""


def _ignore_stop_signals():
    for signum in _STOP_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)


def _interrupted(signum, frame):
    # Once: a terminal's Ctrl-C and the parent's SIGINT both arrive, and the second must not cut the keeping short.
    _ignore_stop_signals()
    raise ShardInterrupted(signum)


def _child(job, pipe, verbose: bool):
    # Started with SIGINT and SIGTERM ignored (LocalRunner._start): a stop during the start (imports, a second or
    # two) is no KeyboardInterrupt traceback; the parent sends it again each second until the shard has ended.
    signal.signal(signal.SIGINT, _interrupted)
    signal.signal(signal.SIGTERM, _interrupted)
    wp.config.log_level = wp.LOG_INFO if verbose else wp.LOG_ERROR
    index = job.shard.index
    try:
        try:
            # The mask may come from the parent too (it holds both signals while it starts a worker), depending on
            # how the process was made: a stop held there is taken now.
            signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)
            result = run_shard(job, report=lambda i, frame: pipe.send(("progress", i, frame)))
        finally:
            _ignore_stop_signals()  # from here on the outcome is known: a later stop changes nothing
        outcome = ("done", index, result)
    except ClothWarpError as err:
        outcome = ("fatal", index, f"{type(err).__name__}\n{err}")
    except KeyboardInterrupt:
        outcome = ("stopped", index, None)
    except BaseException as err:  # noqa: BLE001 - reported to the parent, which retries
        outcome = ("retry", index, str(err))
    try:
        pipe.send(outcome)
    finally:
        pipe.close()


@dataclasses.dataclass
class _Worker:
    process: object
    job: object
    pipe: object
    """The reading end of the worker's pipe."""
    outcome: tuple | None = None
    """(kind, payload) of its last message but progress: ``done``, ``fatal``, ``stopped`` or ``retry``."""
    asked: float = -math.inf
    """When the parent last sent it SIGINT (``time.monotonic()``; again each second until it has ended)."""

    @property
    def stopped(self) -> bool:
        """Asked by the parent to stop."""
        return self.asked > -math.inf


class LocalRunner:
    """Runs shard jobs on worker processes, one per entry of ``devices`` (a device may appear more than once)."""

    def __init__(self, devices: list[str], *, max_retries: int = 3, report=None, verbose: bool = False):
        self.devices = list(devices)
        self.max_retries = int(max_retries)
        self.report = report
        self.verbose = verbose
        self.ctx = multiprocessing.get_context("spawn")
        self.attempts: dict[int, int] = collections.Counter()
        self.abandoned: list = []
        """Jobs whose last attempt failed for a retriable reason (their clip layers are stitched by the caller)."""
        self.failure: Exception | None = None
        """The run's first final error."""

    def run(self, jobs) -> list[dict]:
        """Results of every job in order. After a final error the running shards are stopped (they keep their
        frames so far) and none is started any more; the error is raised once they have ended. An interruption
        stops them the same way and is raised again once they have ended (``STOP_WAIT`` at most)."""
        pending = collections.deque(jobs)
        running: dict[int, _Worker] = {}
        results = {}
        self.failure = None
        try:
            try:
                while running or (pending and self.failure is None):
                    while self.failure is None and pending and len(running) < len(self.devices):
                        slot = next(s for s in range(len(self.devices)) if s not in running)
                        running[slot] = self._start(dataclasses.replace(pending.popleft(), device=self.devices[slot]))
                    self._wait(running, results, pending)
                    if self.failure is not None:
                        self._stop(running)
            except KeyboardInterrupt:
                self._stop(running)
                deadline = time.monotonic() + STOP_WAIT
                while running and time.monotonic() < deadline:
                    self._wait(running, results, pending)
                    self._stop(running)
                raise
        finally:
            for worker in running.values():  # still running after STOP_WAIT, or a second interruption
                worker.process.kill()
                worker.process.join()
                worker.pipe.close()
        if self.failure is not None:
            raise self.failure
        return [results[job.shard.index] for job in jobs]

    def _wait(self, running: dict, results: dict, pending):
        """Waits a second at most for messages and handles them: ended workers leave ``running``, the first final
        error is kept in ``failure``."""
        connection.wait([w.pipe for w in running.values()], timeout=1.0)
        for slot, worker in list(running.items()):
            if self._receive(worker):
                del running[slot]
                self.failure = self._ended(worker, results, self.failure, pending)

    def _stop(self, running: dict):
        """Asks every running worker to stop after its frame and keep its frames so far: SIGINT, sent again each
        second until the worker has ended (it takes the first that reaches its shard and ignores the rest)."""
        now = time.monotonic()
        for worker in running.values():
            if worker.process.pid is not None and now - worker.asked >= 1.0:
                worker.asked = now
                try:
                    os.kill(worker.process.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass

    def _start(self, job) -> _Worker:
        self.attempts[job.shard.index] += 1
        reader, writer = self.ctx.Pipe(duplex=False)
        process = self.ctx.Process(target=_child, args=(job, writer, self.verbose), daemon=True)
        # The worker inherits the signals' dispositions (its mask not always): ignored, so that a stop during its
        # start is no traceback (see _child). The parent holds them meanwhile (a blocked signal stays pending even
        # while ignored), and takes one that came once its own handlers are back.
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
        handlers = {}
        try:
            if threading.current_thread() is threading.main_thread():
                handlers = {signum: signal.signal(signum, signal.SIG_IGN) for signum in _STOP_SIGNALS}
            process.start()
        finally:
            for signum, handler in handlers.items():
                signal.signal(signum, handler)
            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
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
        if kind == "stopped" or worker.stopped:
            return failure  # its frames so far are in its partial layer
        if kind == "died" and worker.process.exitcode == MAIN_GUARD_EXIT:
            script = getattr(sys.modules.get("__main__"), "__file__", None) or "that started the run"
            return failure if failure is not None else ShardError(MAIN_GUARD_MESSAGE.format(script=script))
        if kind == "retry":
            reason = payload
        else:
            reason = f"{job.shard.describe()}: its worker died (exit status {worker.process.exitcode})"
        if self.attempts[index] <= self.max_retries:
            pending.appendleft(job)
            return failure
        self.abandoned.append(job)
        error = RetriableShardError(f"{reason} (after {self.attempts[index]} attempts)")
        return failure if failure is not None else error
