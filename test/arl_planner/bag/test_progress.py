"""Progress in a log that is not a terminal: plain lines, no carriage-return frames."""

import io

from arl_planner.bag.progress import PlainProgress, progress


def test_a_log_gets_plain_lines_and_no_carriage_returns():
    log = io.StringIO()  # not a terminal
    bar = progress(100, desc="training", unit="step", file=log, interval=0.0)
    assert isinstance(bar, PlainProgress)
    bar.update(40)
    bar.set_postfix_str("eval 12.0 @ 40")
    bar.update(60)
    bar.close()
    bar.close()  # once
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue()
    assert len(lines) == 3 and lines[0].startswith("training: 40/100 step")
    assert lines[-1].startswith("training: 100/100 step") and "eval 12.0 @ 40" in lines[-1]


def test_lines_come_at_most_every_interval():
    log = io.StringIO()
    bar = progress(10, file=log, interval=3600.0)
    for _ in range(10):
        bar.update()
    bar.close()
    assert log.getvalue().count("\n") == 1  # only the closing line


def test_a_disabled_bar_writes_nothing():
    log = io.StringIO()
    bar = progress(10, file=log, disable=True)
    bar.update(10)
    bar.close()
    assert log.getvalue() == ""
