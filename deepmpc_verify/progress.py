"""Progress bars on stderr (rich): the :class:`~deepmpc_verify.pipeline.Reporter` the CLI passes in."""

from __future__ import annotations

from contextlib import contextmanager

from .pipeline import Reporter


class Notes(Reporter):
    """``--quiet``: no bars, but every note (a resumed job, a saved entry that is recomputed, a wait) on stderr."""

    def note(self, text: str) -> None:
        """One line on stderr, as written."""
        import sys

        sys.stderr.write(text.rstrip("\n") + "\n")
        sys.stderr.flush()


class ProgressBars(Reporter):
    """Bars for the runs and for the trainings of the hidden layers they contain."""

    @contextmanager
    def runs(self, label: str, total: int, trainings: int = 0):
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        console = Console(stderr=True)
        with Progress(TextColumn("{task.description:<18}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                      console=console, transient=False) as progress:
            runs = progress.add_task(label, total=total)
            train = progress.add_task("trainings", total=trainings or None) if trainings else None

            def tick(task=None, traj=None):
                progress.advance(runs)
                if train is not None and traj is not None:
                    progress.advance(train, len(traj.events))

            yield tick

    def note(self, text: str) -> None:
        """One line on stderr, as written (never read as rich markup)."""
        from rich.console import Console

        Console(stderr=True).print(text, markup=False, highlight=False, emoji=False, soft_wrap=True)
