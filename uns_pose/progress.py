"""One progress bar for a whole run — videos prepared, neural meshes, pairs — whatever executes
them: each stage declares how many items it has when it knows, and ticks one per item as its
results come back (in order locally, as they finish on Ray).

    bar = RunProgress("align car")
    bar.stage("prepare", 15)
    for index, result in executor.map(prepare_video, tasks, names, desc="prepare car"):
        bar.tick("prepare")
    bar.close()   # align car: 100%|████| 93/93 [prepare 15/15 · neural meshes 12/12 · pairs 66/66]

A stage function takes ``progress: bool | RunProgress``: ``True`` draws a bar of its own, ``False``
none, a :class:`RunProgress` adds the stage to the caller's bar (see :func:`run_progress`).
"""

from __future__ import annotations

import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable, Iterator

from tqdm import tqdm


def notice(message: str, *, file=None) -> None:
    """Print one notice line above any progress bar on the terminal, never glued to the bar's line
    (``tqdm.write`` clears the bars, writes the line and draws them again); stdout by default."""
    tqdm.write(message, file=sys.stdout if file is None else file)
    (sys.stdout if file is None else file).flush()


@dataclass(frozen=True)
class StageProgress:
    """One stage of a run as a page shows it: items done of its total, seconds since it was
    declared (frozen when its last item is done), and the seconds left at its pace so far."""

    name: str
    done: int
    total: int
    elapsed_s: float

    @property
    def finished(self) -> bool:
        return self.done >= self.total

    @property
    def remaining_s(self) -> float | None:
        """Seconds left at this stage's pace (None before its first item: too early to say)."""
        if self.finished:
            return 0.0
        return None if self.done == 0 else self.elapsed_s * (self.total - self.done) / self.done

    def describe(self) -> str:
        """``neural meshes 3/12, 7 s, about 21 s to go`` (``..., done in 28 s`` once finished)."""
        if self.finished:
            return f"{self.name} {self.done}/{self.total}, done in {format_seconds(self.elapsed_s)}"
        left = self.remaining_s
        return (f"{self.name} {self.done}/{self.total}, {format_seconds(self.elapsed_s)}"
                + ("" if left is None else f", about {format_seconds(left)} to go"))


def format_seconds(seconds: float) -> str:
    """``7 s``, ``85 s``, ``3 min``: how long, as a person reads it."""
    return f"{seconds:.0f} s" if seconds < 90 else f"{seconds / 60:.0f} min"


class RunProgress:
    """A tqdm bar whose total is the sum of its stages' items; the postfix shows each stage. Each
    stage's start and end are timed (:meth:`snapshot`), and every change is told to the listeners
    (:meth:`listen`: the inspector's page shows the stages as the terminal's bar does)."""

    def __init__(self, desc: str, *, enabled: bool = True, clock: Callable[[], float] = time.perf_counter):
        self.desc, self.enabled, self.clock = desc, enabled, clock
        self._bar: tqdm | None = None  # drawn at the first stage: a run refused before any work draws nothing
        self.stages: dict[str, list[int]] = {}  # name -> [done, total], in the order declared
        self._times: dict[str, list[float | None]] = {}  # name -> [declared at, finished at or None]
        self._listeners: list[Callable[[list[StageProgress]], None]] = []
        self._lock = threading.Lock()

    def listen(self, listener: Callable[[list[StageProgress]], None]) -> None:
        """Call ``listener(self.snapshot())`` after every change (on the thread that made it)."""
        self._listeners.append(listener)

    def stage(self, name: str, total: int) -> None:
        """Declare ``total`` items of stage ``name`` (again: its count restarts, the bar's total follows)."""
        with self._lock:
            self.stages[name] = [0, total]
            now = self.clock()
            self._times[name] = [now, now if total == 0 else None]
        if self._bar is None:
            self._bar = tqdm(total=self.counts[1], initial=self.counts[0], desc=self.desc, unit="item", disable=not self.enabled,
                             dynamic_ncols=True)
        self._draw()

    def tick(self, name: str, count: int = 1) -> None:
        """``count`` more items of stage ``name`` are done."""
        with self._lock:
            self.stages[name][0] += count
            if self.stages[name][0] >= self.stages[name][1] and self._times[name][1] is None:
                self._times[name][1] = self.clock()
        self._draw()

    def snapshot(self) -> list[StageProgress]:
        """Every stage declared so far, in order, with its counts and times."""
        now = self.clock()
        with self._lock:
            return [StageProgress(name, done, total, (end if end is not None else now) - start)
                    for (name, (done, total)), (start, end) in zip(self.stages.items(), self._times.values())]

    @property
    def counts(self) -> tuple[int, int]:
        """(items done, items declared) over all stages."""
        return sum(d for d, _ in self.stages.values()), sum(t for _, t in self.stages.values())

    def describe(self) -> str:
        """``prepare 15/15 · neural meshes 3/12``: every stage declared so far."""
        return " · ".join(f"{name} {done}/{total}" for name, (done, total) in self.stages.items())

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()

    def _draw(self) -> None:
        self._bar.n, self._bar.total = self.counts
        self._bar.set_postfix_str(self.describe(), refresh=True)
        if self._listeners:
            snapshot = self.snapshot()
            for listener in list(self._listeners):
                listener(snapshot)


@contextmanager
def run_progress(progress: bool | RunProgress, desc: str) -> Iterator[RunProgress]:
    """The caller's bar, or a bar of this stage's own (drawn when ``progress`` is True), closed at the end."""
    if isinstance(progress, RunProgress):
        yield progress
        return
    bar = RunProgress(desc, enabled=bool(progress))
    try:
        yield bar
    finally:
        bar.close()
