"""The background trainer: keeps refining every registered network from its own training set.

Paper section 5: "NOVICE continuously improves the mappings of each neural network by
randomly selecting items from the training sets, running the networks forward, and then
back-propagating the errors." This module owns the one thread (named ``novice-trainer``)
that does this while the robot works.

Scheduling: round robin over the registered networks, ``steps_per_round`` presentations
per network per round, done in chunks of ``chunk_steps``. Networks with an empty set are
skipped; with nothing to train the thread waits instead of spinning.

Not stalling the control path: ``Network.train`` works on private weights and publishes a
snapshot at the end of each chunk, so ``predict`` never waits for a lock. What remains is
Python's GIL: a thread doing small numpy operations holds it until the interpreter's
switch interval (5 ms) forces a hand-over, which would delay a control-path ``predict`` by
up to 5 ms. So after every chunk (10 steps, about 0.2 ms of work) the trainer sleeps
``yield_s`` (50 us), which releases the GIL and lets a waiting thread run at once.
``bench/nets.py`` measures it: a thread predicting once per millisecond finishes a median
0.1 ms and a 99th percentile 0.6-0.8 ms later than with no trainer (chunks of 25: 0.3 and
1.2-1.3 ms; no yields: 2.3 and 8 ms), at about 25,000 training steps per second on one core
(chunks of 25: 34,000). Those figures are for a machine with a spare core; with other
CPU-bound processes competing for the cores the 99th percentile grew to 1.6-1.9 ms (the OS,
not the GIL, then decides when the waiting thread runs). ``duty`` < 1 leaves gaps in
which the control path never waits (30%: p99 0.3-0.5 ms).

CPU limit: ``duty`` (0 < duty <= 1) is the fraction of wall time spent training; after each
round the thread sleeps so that training time / total time ~= duty. ``settle_steps``, when
set, bounds the work on a set that does not change: a network is trained for that many
presentations after its training set last changed (a sample added, replaced or retired) and
then left alone until it changes again, so an idle robot costs no CPU (``None``: train for
ever, the paper's literal "continuously").
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Iterable
from typing import Any, Self

import numpy as np

from noviced.nets import Network

log = logging.getLogger(__name__)

THREAD_NAME = "novice-trainer"
_IDLE_POLL_S = 0.05  # how often an idle trainer looks for new samples


class BackgroundTrainer:
    """Round-robin trainer thread over registered networks.

    ``pause()`` returns once no background training is in progress (the current chunk, at
    most ``chunk_steps`` presentations, finishes first); ``train_now`` trains synchronously
    on the caller's thread (for the training procedures); ``close()`` stops and joins.
    """

    def __init__(
        self,
        networks: Iterable[Network] = (),
        *,
        steps_per_round: int = 200,
        chunk_steps: int = 10,
        yield_s: float = 5e-5,
        duty: float = 1.0,
        settle_steps: int | None = None,
        seed: int = 0,
        start: bool = True,
    ) -> None:
        if steps_per_round < 1 or chunk_steps < 1:
            raise ValueError(f"steps_per_round and chunk_steps must be >= 1, got {steps_per_round}, {chunk_steps}")
        if not 0.0 < duty <= 1.0:
            raise ValueError(f"duty must be in (0, 1], got {duty}")
        if yield_s < 0:
            raise ValueError(f"yield_s must be >= 0, got {yield_s}")
        if settle_steps is not None and settle_steps < 1:
            raise ValueError(f"settle_steps must be >= 1 or None, got {settle_steps}")
        self.settle_steps = settle_steps
        self._set_version: dict[str, int] = {}  # each network's training-set version last seen
        self._since_change: collections.Counter[str] = collections.Counter()
        self.steps_per_round = int(steps_per_round)
        self.chunk_steps = int(chunk_steps)
        self.yield_s = float(yield_s)
        self.duty = float(duty)
        self._seeds = np.random.SeedSequence(seed)
        self._networks: dict[str, Network] = {}
        self._rngs: dict[str, np.random.Generator] = {}
        self._steps: collections.Counter[str] = collections.Counter()
        self._steps_now: collections.Counter[str] = collections.Counter()
        self._errors: collections.Counter[str] = collections.Counter()
        self._rounds = 0
        self._window: collections.deque[tuple[float, dict[str, int]]] = collections.deque(maxlen=64)
        self._cond = threading.Condition()
        self._paused = False
        self._busy = False
        self._stopping = False
        self._thread: threading.Thread | None = None
        for network in networks:
            self.register(network)
        if start:
            self.start()

    # --- registration ---

    def register(self, network: Network) -> None:
        """Add a network (replacing one of the same name)."""
        with self._cond:
            self._networks[network.name] = network
            self._rngs[network.name] = np.random.default_rng(self._seeds.spawn(1)[0])
            self._cond.notify_all()

    def unregister(self, name: str) -> None:
        """Remove a network; on return the background thread no longer trains it."""
        with self._cond:
            network = self._networks.pop(name, None)
            self._rngs.pop(name, None)
        if network is not None:
            # The thread checks registration while holding the network's lock, so once we
            # have held that lock no chunk of it is running or can start.
            with network.lock:
                pass

    @property
    def networks(self) -> dict[str, Network]:
        with self._cond:
            return dict(self._networks)

    # --- lifecycle ---

    def start(self) -> None:
        with self._cond:
            if self._thread is not None:
                return
            if self._stopping:
                raise RuntimeError("BackgroundTrainer was closed; make a new one")
            self._thread = threading.Thread(target=self._run, name=THREAD_NAME, daemon=True)
            self._thread.start()
        log.info("background trainer started (%d networks, %d steps per round)", len(self._networks),
                 self.steps_per_round)

    def pause(self) -> None:
        """Stop background training; returns once no chunk is in progress."""
        with self._cond:
            self._paused = True
            self._cond.notify_all()
            if threading.current_thread() is not self._thread:
                while self._busy:
                    self._cond.wait()

    def resume(self) -> None:
        with self._cond:
            self._paused = False
            self._cond.notify_all()

    @property
    def paused(self) -> bool:
        return self._paused

    @property
    def running(self) -> bool:
        thread = self._thread
        return thread is not None and thread.is_alive()

    def close(self, timeout: float = 5.0) -> None:
        """Stop the thread and join it (idempotent)."""
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
            thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)
            if thread.is_alive():
                raise RuntimeError(f"background trainer thread did not stop within {timeout} s")
        log.info("background trainer closed after %d rounds", self._rounds)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- synchronous training ---

    def train_now(self, network: Network, steps: int, rng: np.random.Generator | None = None) -> int:
        """Train ``network`` for ``steps`` presentations on the calling thread; returns steps done.

        Safe while the background thread runs: both serialise on the network's lock.
        """
        if rng is None:
            with self._cond:
                rng = np.random.default_rng(self._seeds.spawn(1)[0])
        done = 0
        while done < steps:
            chunk = min(self.steps_per_round, steps - done)
            trained = network.train(chunk, rng)
            if trained == 0:
                break
            done += trained
        with self._cond:
            self._steps_now[network.name] += done
        return done

    # --- statistics ---

    def stats(self, errors: bool = False) -> dict[str, Any]:
        """Steps per network (background and ``train_now``), recent rates, versions, set sizes.

        ``errors=True`` adds each network's RMS error over its own set (costs a forward pass
        over every set).
        """
        with self._cond:
            networks = dict(self._networks)
            steps = dict(self._steps)
            steps_now = dict(self._steps_now)
            failures = dict(self._errors)
            window = list(self._window)
            rounds = self._rounds
            settled = dict(self._since_change)
        rates: dict[str, float] = {}
        if len(window) >= 2 and window[-1][0] > window[0][0]:
            (t0, first), (t1, last) = window[0], window[-1]
            for name in last:
                rates[name] = (last[name] - first.get(name, 0)) / (t1 - t0)
        per_network: dict[str, dict[str, Any]] = {}
        for name, net in networks.items():
            entry: dict[str, Any] = {
                "steps": steps.get(name, 0),
                "steps_now": steps_now.get(name, 0),
                "steps_per_s": rates.get(name, 0.0),
                "version": net.version,
                "samples": len(net.training_set),
                "failures": failures.get(name, 0),
                "settled": self.settle_steps is not None and settled.get(name, 0) >= self.settle_steps,
            }
            if errors:
                entry["error"] = net.error()
            per_network[name] = entry
        return {
            "running": self.running,
            "paused": self._paused,
            "rounds": rounds,
            "steps": sum(steps.values()),
            "steps_per_s": sum(rates.values()),
            "networks": per_network,
        }

    # --- the thread ---

    def _run(self) -> None:
        try:
            while True:
                with self._cond:
                    while not self._stopping and (self._paused or not self._trainable()):
                        self._cond.wait(_IDLE_POLL_S)
                    if self._stopping:
                        return
                    self._busy = True
                    work = [(name, net, self._rngs[name]) for name, net in self._networks.items()
                            if self._wanted(name, net)]
                started = time.perf_counter()
                try:
                    for name, net, rng in work:
                        if not self._train_round(name, net, rng):
                            break
                finally:
                    with self._cond:
                        self._busy = False
                        self._rounds += 1
                        self._window.append((time.monotonic(), dict(self._steps)))
                        self._cond.notify_all()
                if self.duty < 1.0:
                    idle = (time.perf_counter() - started) * (1.0 - self.duty) / self.duty
                    with self._cond:
                        self._cond.wait_for(lambda: self._stopping, idle)
        except Exception:  # the thread must never die silently
            log.exception("background trainer stopped by an unexpected error")
            raise

    def _trainable(self) -> bool:
        return any(self._wanted(name, net) for name, net in self._networks.items())

    def _wanted(self, name: str, net: Network) -> bool:
        """Whether ``net`` has samples and, with ``settle_steps``, has not settled since its
        set last changed (lock held)."""
        if not len(net.training_set):
            return False
        if self.settle_steps is None:
            return True
        version = net.training_set.version
        if self._set_version.get(name) != version:
            self._set_version[name] = version
            self._since_change[name] = 0
        return self._since_change[name] < self.settle_steps

    def _train_round(self, name: str, net: Network, rng: np.random.Generator) -> bool:
        """One network's share of a round; False when a pause or close interrupts it."""
        done = 0
        while done < self.steps_per_round:
            if self._paused or self._stopping:
                return False
            chunk = min(self.chunk_steps, self.steps_per_round - done)
            try:
                with net.lock:
                    if self._networks.get(name) is not net:  # unregistered meanwhile
                        return True
                    trained = net.train(chunk, rng)
            except Exception:
                # A network that fails (a bug, a corrupt sample) must not stop the others.
                with self._cond:
                    self._errors[name] += 1
                    count = self._errors[name]
                if count == 1 or count % 1000 == 0:
                    log.exception("training %s failed (%d times)", name, count)
                return True
            if trained == 0:
                return True
            done += trained
            with self._cond:
                self._steps[name] += trained
                self._since_change[name] += trained
            # Release the GIL so a control-path thread waiting for it runs now, not after 5 ms.
            time.sleep(self.yield_s)
        return True


__all__ = ["THREAD_NAME", "BackgroundTrainer"]
