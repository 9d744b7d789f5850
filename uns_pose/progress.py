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
from contextlib import contextmanager
from typing import Iterator

from tqdm import tqdm


def notice(message: str, *, file=None) -> None:
    """Print one notice line above any progress bar on the terminal, never glued to the bar's line
    (``tqdm.write`` clears the bars, writes the line and draws them again); stdout by default."""
    tqdm.write(message, file=sys.stdout if file is None else file)
    (sys.stdout if file is None else file).flush()


class RunProgress:
    """A tqdm bar whose total is the sum of its stages' items; the postfix shows each stage."""

    def __init__(self, desc: str, *, enabled: bool = True):
        self.desc, self.enabled = desc, enabled
        self._bar: tqdm | None = None  # drawn at the first stage: a run refused before any work draws nothing
        self.stages: dict[str, list[int]] = {}  # name -> [done, total], in the order declared

    def stage(self, name: str, total: int) -> None:
        """Declare ``total`` items of stage ``name`` (again: its count restarts, the bar's total follows)."""
        self.stages[name] = [0, total]
        if self._bar is None:
            self._bar = tqdm(total=self.counts[1], initial=self.counts[0], desc=self.desc, unit="item", disable=not self.enabled,
                             dynamic_ncols=True)
        self._draw()

    def tick(self, name: str, count: int = 1) -> None:
        """``count`` more items of stage ``name`` are done."""
        self.stages[name][0] += count
        self._draw()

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
