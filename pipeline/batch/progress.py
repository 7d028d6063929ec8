"""Progress of a batch: a bar on a terminal, one line per scan otherwise, and the closing summary table."""

from __future__ import annotations

import click


class _Progress:
    """An overall bar and the scans in flight (rich, on a terminal), or one log line per scan."""

    def __init__(self, total: int, live: bool):
        self.total, self.done, self.live = total, 0, live
        self._tasks = {}
        if live:
            from rich.console import Console
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress, SpinnerColumn, TextColumn,
                                       TimeElapsedColumn, TimeRemainingColumn)

            self.console = Console(stderr=True)
            self.bar = Progress(SpinnerColumn(), TextColumn("{task.description}"), BarColumn(),
                                MofNCompleteColumn(), TimeElapsedColumn(), TextColumn("eta"),
                                TimeRemainingColumn(), console=self.console, transient=False)
            self.overall = self.bar.add_task("scans", total=total)
            self.bar.start()

    def started(self, rel):
        if self.live:
            self._tasks[rel] = self.bar.add_task(f"  {rel}", total=None)

    def finished(self, rel, entry):
        self.done += 1
        if self.live:
            task = self._tasks.pop(rel, None)
            if task is not None:
                self.bar.remove_task(task)
            self.bar.advance(self.overall)
        status = entry["status"]
        if status == "failed":
            self.say(f"scanmend: error: {rel}: {entry['error']}")
        elif not self.live:
            what = ("up to date" if status == "skipped" else
                    f"{entry['holes']} hole(s), {entry['filled']} filled, {entry['fallback']} fallback")
            self.say(f"scanmend: [{self.done}/{self.total}] {rel}: {status}: {what}; {entry['seconds']:.2f} s")

    def dropped(self, rel):
        if self.live and rel in self._tasks:
            self.bar.remove_task(self._tasks.pop(rel))

    def say(self, line):
        if self.live:
            self.bar.console.print(line, markup=False, highlight=False)
        else:
            click.echo(line, err=True)

    def stop(self):
        if self.live:
            self.bar.stop()


def _print_summary(echo, jobs, entries):
    rows = [("scan", "holes", "filled", "fallbacks", "seconds", "status")]
    for j in jobs:
        e = entries[j.rel]
        num = lambda k: "-" if e.get(k) is None else str(e[k])  # noqa: E731
        secs = "-" if e["status"] == "not run" else f"{e.get('seconds', 0.0):.2f}"
        rows.append((j.rel, num("holes"), num("filled"), num("fallback"), secs, e["status"]))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for k, r in enumerate(rows):
        echo("  ".join(c.ljust(w) if i in (0, 5) else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
             .rstrip())
        if k == 0:
            echo("  ".join("-" * w for w in widths))
