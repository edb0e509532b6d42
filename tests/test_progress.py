"""Progress bars in a log: one plain line at most every LOG_INTERVAL seconds and
the last state, never every redraw with carriage returns (pvnet_data.progress)."""

from __future__ import annotations

import io

from pvnet_data import progress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_log_gets_a_few_plain_lines():
    log = io.StringIO()
    for _ in progress.progress_bar(range(3000), desc="demo/renders", unit="img", file=log):
        pass
    text = log.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert 1 <= len(lines) <= 2 and lines[-1].startswith("demo/renders: 100%") and "3000/3000" in lines[-1]


def test_a_terminal_gets_the_live_bar():
    term = _Terminal()
    for _ in progress.progress_bar(range(50), desc="x", file=term, mininterval=0, miniters=1):
        pass
    assert term.getvalue().count("\r") > 10
