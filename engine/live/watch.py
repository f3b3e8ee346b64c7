"""``gdance live SCORE --watch``: a performance that plays each saved version of its score.

:class:`WatchedPerformance` is a :class:`engine.live.loop.LiveSource` around a stepped
:class:`engine.live.performance.Performance`. Every few frames it looks at the score's files
(the score and what it includes: modification time and size); when one changed it checks the
score again and, if it checks clean, switches the performance to it from the next frames
(:meth:`~engine.live.performance.Performance.switch`: voices and dancers with unchanged names keep
their state). A version with errors prints them and the old one plays on. The performance's
:attr:`~engine.live.performance.Performance.versions` and controller timeline replay offline
with :func:`engine.rendering.stream.render_versions`.

It renders in the loop's thread (stepped mode), not in a render process: fine for scores that
render well ahead of real time on one core.
"""

from __future__ import annotations

import os
import sys
from typing import TextIO

from corpus.errors import GdanceError
from engine.live.performance import LIVE_CONTROL_DELAY, Performance
from engine.score.loading import file_stamps, score_files

__all__ = ["CHECK_EVERY", "WatchedPerformance"]

#: Frames between two looks at the score's files (0.1 s at 50 fps).
CHECK_EVERY = 5


class WatchedPerformance:
    """A live source playing ``path`` and every version of it saved while it plays.

    ``corpus``, ``seed``: as :class:`Performance`; ``log``: where switches and errors are
    printed (stderr). Attributes: ``performance`` (the :class:`Performance`), ``errors`` (how
    many saved versions did not check).
    """

    # run_live renders in the background when a source has start/stop: this one is stepped.
    start = None
    stop = None

    def __init__(self, path: str | os.PathLike, corpus=None, seed: int | None = None,
                 control_delay: int = LIVE_CONTROL_DELAY, log: TextIO | None = None):
        self.path = str(path)
        self.log = log if log is not None else sys.stderr
        self.performance = Performance(self.path, corpus, seed, control_delay=control_delay)
        self.errors = 0
        self._files = score_files(self.path)
        self._seen = file_stamps(self._files)

    def __getattr__(self, name):  # fps, duration, dancers, bindings, motions, work, prepare, ...
        return getattr(self.performance, name)

    def next_frame(self):
        perf = self.performance
        if perf.frame % CHECK_EVERY == 0:
            self.check()
        return perf.next_frame()

    def check(self) -> bool:
        """Look at the score's files; switch to a changed version that checks clean. Returns
        whether the performance switched."""
        now = file_stamps(self._files)
        if now == self._seen:
            return False
        self._seen = now
        perf = self.performance
        try:
            frame = perf.switch(self.path)  # read and checked again
        except GdanceError as e:
            self.errors += 1
            print(f"gdance live: {os.path.basename(self.path)} not played: {e}", file=self.log)
            if e.detail:
                print(e.detail, file=self.log)
            return False
        finally:
            files = score_files(self.path)
            if files != self._files:
                self._files, self._seen = files, file_stamps(files)
        print(f"gdance live: {os.path.basename(self.path)} version {len(perf.versions)} plays from "
              f"{frame / perf.stream.fps:.2f} s", file=self.log)
        return True
