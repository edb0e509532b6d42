"""Progress bars that suit where they are written.

On a terminal, tqdm's live bar. Where standard error is not a terminal (a log
file, CI, ``nohup``), a bar's every refresh would be kept: there each bar writes
one plain line at most every :data:`LOG_INTERVAL` seconds, and its last state
when it closes, with no carriage returns.
"""

from __future__ import annotations

import sys

__all__ = ["LOG_INTERVAL", "progress_bar"]

#: Seconds between two lines of a bar written to a log (not a terminal).
LOG_INTERVAL = 10.0


class _Lines:
    """A stream for tqdm that turns each redraw into one line of a log."""

    def __init__(self, stream):
        self.stream = stream

    def write(self, text: str) -> None:
        text = text.replace("\r", "").strip()
        if text:
            self.stream.write(text + "\n")

    def flush(self) -> None:
        self.stream.flush()


def progress_bar(iterable=None, **options):
    """``tqdm(iterable, **options)``, as the module docstring says for where it is written."""
    from tqdm import tqdm

    stream = options.pop("file", None) or sys.stderr
    if not getattr(stream, "isatty", lambda: False)():
        options.update(file=_Lines(stream), mininterval=LOG_INTERVAL, maxinterval=LOG_INTERVAL,
                       dynamic_ncols=False, ncols=100)
    else:
        options["file"] = stream
    return tqdm(iterable, **options)
