"""DP's progress over the steps of its recursions: a :func:`hevoc.progress.progress` bar."""

from __future__ import annotations

from ..progress import progress

__all__ = ["Progress"]


class Progress:
    """A bar over ``total`` steps labelled ``label``, advanced to an absolute count by
    :meth:`update`; ``quiet`` True: none, False: always, None: where someone watches
    (:func:`hevoc.progress.progress_enabled`)."""

    def __init__(self, total: int, label: str, quiet: bool | None):
        self.total, self.done = total, 0
        self.bar = progress(total, label, enabled=None if quiet is None else not quiet)

    def update(self, done: int) -> None:
        self.bar.update(done - self.done)
        self.done = done
        if done >= self.total:
            self.bar.close()
