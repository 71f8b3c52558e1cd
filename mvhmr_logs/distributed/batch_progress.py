"""A batch's progress on stderr: one bar for the batch (recordings finished) and one for the
recording being processed (frame sets), as ``process``'s own bar shows them."""

from __future__ import annotations

import time
from typing import Any


class BatchProgress:
    """The batch's bar; ``for_file`` gives the progress object one recording's run reports to
    (``start``, ``advance``, ``message``, ``stop``). ``quiet``: prints nothing."""

    def __init__(self, files: int, quiet: bool = False) -> None:
        self.quiet = quiet
        self._progress: Any = None
        if quiet:
            return
        from rich import progress as bars
        from rich.console import Console

        # the batch's row counts recordings, a recording's frame sets; its rate goes in its info
        columns = (bars.TextColumn("[bold]{task.description}"), bars.BarColumn(), bars.MofNCompleteColumn(),
                   bars.TimeElapsedColumn(), bars.TextColumn("{task.fields[info]}"))
        self._progress = bars.Progress(*columns, console=Console(stderr=True))
        self._progress.start()
        self._batch = self._progress.add_task("batch", total=files, info="")

    def message(self, text: str) -> None:
        """A line above the bars."""
        if self._progress is not None:
            self._progress.console.print(text)

    def file_done(self, info: str = "") -> None:
        """One more recording finished (done, failed or skipped)."""
        if self._progress is not None:
            self._progress.update(self._batch, advance=1, info=info)

    def for_file(self, name: str) -> FileProgress:
        """The progress of the run on recording ``name``."""
        return FileProgress(self, name)

    def stop(self) -> None:
        if self._progress is not None:
            self._progress.stop()
            self._progress = None


class FileProgress:
    """One recording's bar under the batch's; the interface ``pipeline.process`` reports to."""

    def __init__(self, batch: BatchProgress, name: str) -> None:
        self.batch = batch
        self.name = name
        self._task: Any = None
        self._t0 = time.perf_counter()
        self._done0 = self._done = 0

    def message(self, text: str) -> None:
        self.batch.message(f"{self.name}: {text}")

    def start(self, total: int | None, done: int = 0) -> None:
        progress = self.batch._progress
        if progress is None:
            return
        self._task = progress.add_task(self.name, total=total, completed=done, info="")
        self._t0, self._done0, self._done = time.perf_counter(), done, done

    def advance(self, n: int, info: str = "") -> None:
        progress = self.batch._progress
        if progress is None or self._task is None:
            return
        self._done += n
        rate = (self._done - self._done0) / max(time.perf_counter() - self._t0, 1e-9)
        progress.update(self._task, advance=n, info=f"{rate:.2f} frames/s  {info}")

    def stop(self) -> None:
        progress = self.batch._progress
        if progress is not None and self._task is not None:
            progress.remove_task(self._task)  # the batch's bar keeps the count
            self._task = None
