"""Work the inspector runs behind its page: one daemon thread per job, its progress told to every
listener, then exactly one outcome — its result or an error line — even to a listener that
subscribes after the end (:class:`viewer.pipeline.BackgroundPipeline`,
:class:`viewer.training.BackgroundTraining`)."""

from __future__ import annotations

import threading
from typing import Callable


class BackgroundJob:
    """Subclasses implement :meth:`_run`, which sets :attr:`result` or :attr:`error`, calls
    :meth:`_publish` with each progress update, and ends with :meth:`_finish`."""

    thread_name = "inspector-job"
    stopped = "the job stopped"
    """The error line when the job ended with neither a result nor an error."""

    def __init__(self):
        self.result = None
        self.error: str | None = None
        self.done = threading.Event()
        self._lock = threading.Lock()
        self._listeners: list[tuple[Callable, Callable, Callable]] = []

    def subscribe(self, on_progress: Callable, on_done: Callable, on_error: Callable[[str], None]) -> None:
        """Register a listener; one that comes after the end is told the outcome at once."""
        with self._lock:
            self._listeners.append((on_progress, on_done, on_error))
            finished = self.done.is_set()
        if finished:
            self._tell(on_done, on_error)

    def start(self) -> "BackgroundJob":
        threading.Thread(target=self._run, daemon=True, name=self.thread_name).start()
        return self

    def _run(self) -> None:
        raise NotImplementedError

    def _deliver(self, on_done: Callable) -> None:
        """Hand the result to one listener (a subclass may unpack it)."""
        on_done(self.result)

    def _publish(self, progress) -> None:
        with self._lock:
            listeners = list(self._listeners)
        for on_progress, _, _ in listeners:
            on_progress(progress)

    def _tell(self, on_done: Callable, on_error: Callable[[str], None]) -> None:
        if self.result is not None:
            self._deliver(on_done)
        else:
            on_error(self.error or self.stopped)

    def _finish(self) -> None:
        """Mark the job done and tell every listener its outcome (call it last, outside any lock)."""
        with self._lock:
            self.done.set()
            listeners = list(self._listeners)
        for _, on_done, on_error in listeners:
            self._tell(on_done, on_error)
