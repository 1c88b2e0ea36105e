"""The progress display of a run: a rich bar with episodes/s and ETA, or plain lines off a terminal."""

from __future__ import annotations

import sys
import time


class Progress:
    """A rich progress bar with episodes/s and ETA; plain lines every 30 s when stderr is not a terminal."""

    def __init__(self, total: int, enabled: bool, label: str = "evaluating"):
        self.label = label
        self.total, self.done, self.start, self.last_line = total, 0, time.perf_counter(), time.perf_counter()
        self.bar = None
        self.plain = False
        if not enabled or total == 0:
            return
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        console = Console(stderr=True)
        if not console.is_terminal:
            self.plain = True
            return
        self.bar = Progress(
            TextColumn(label), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[rate]}"),
            TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(), console=console,
        )
        self.bar.start()
        self.task = self.bar.add_task(label, total=total, rate="")

    def advance(self) -> None:
        self.done += 1
        now = time.perf_counter()
        rate = self.done / max(now - self.start, 1e-9)
        if self.bar is not None:
            self.bar.update(self.task, advance=1, rate=f"{rate:.1f} ep/s")
        elif self.plain and (now - self.last_line > 30 or self.done == self.total):
            self.last_line = now
            eta = (self.total - self.done) / rate
            print(f"{self.label}: {self.done}/{self.total}, {rate:.1f} ep/s, ETA {eta:.0f} s", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()
