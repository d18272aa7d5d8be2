"""What a sweep reports when it is interrupted, and what its one-axis plots say (issue 27,
item 17): a point no worker started stays pending (only a started one is ``interrupted``);
the line of a one-axis sweep's plot is not "the mean over the other axes"."""

from __future__ import annotations

import os
import time

import pytest

from timing import HANG_S

from formlearn_sym.sweep import runner
from formlearn_sym.sweep.plots import sweep_figure


class _Future:
    def __init__(self, rec):
        self.rec, self.key, self.cancelled = rec, rec["key"], False

    def result(self):
        return self.rec

    def cancel(self):
        self.cancelled = True


class _Client:
    def __init__(self):
        self.futures = []

    def submit(self, fn, payload, key, pure):
        fut = _Future({"key": payload["key"], "status": "ok"})
        self.futures.append(fut)
        return fut


def test_interrupt_records_only_the_points_that_started(tmp_path, monkeypatch):
    # three points: "a" finished, "b" began (its folder has a fresh file), "c" waited for a
    # worker (its folder is from an earlier sweep, untouched since): Ctrl-C after "a"
    payloads = []
    for key in ("a", "b", "c"):
        d = tmp_path / key
        d.mkdir()
        payloads.append({"key": key, "out_dir": str(d)})
    old = time.time() - 3600
    (tmp_path / "c" / "point.json").write_text("{}")
    os.utime(tmp_path / "c" / "point.json", (old, old))

    def completed(futs):
        yield futs[0]
        (tmp_path / "b" / ".formlearn-staging-1-0").mkdir()  # "b" starts its run
        raise KeyboardInterrupt

    import distributed

    monkeypatch.setattr(distributed, "as_completed", completed)
    client, got = _Client(), []
    with pytest.raises(KeyboardInterrupt):
        runner._gather(client, payloads, got.append)
    assert [(r["key"], r["status"]) for r in got] == [("a", "ok"), ("b", "interrupted")]
    assert all(f.cancelled for f in client.futures)


def test_worker_setup_leaves_sigint_to_the_sweep():
    import signal
    import subprocess
    import sys

    code = ("import signal\nfrom formlearn_sym.sweep.runner import _worker_setup\n_worker_setup()\n"
            "print(signal.getsignal(signal.SIGINT) is signal.SIG_IGN)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=HANG_S)
    assert r.stdout.strip() == "True", r.stderr
    assert signal.getsignal(signal.SIGINT) is not signal.SIG_IGN  # not in this process


def _rows(values, repeat=1):
    return [{"status": "ok", "gains.Gamma": v, "learning.tracking_rms.max": 0.1 / v + 0.01 * k}
            for v in values for k in range(repeat)]


@pytest.mark.parametrize("repeat, other_axes, label", [
    (1, False, "the points, joined"),
    (3, False, "mean of the points at each value"),
    (3, True, "mean over the other axes"),
])
def test_line_legend_says_what_the_line_is(repeat, other_axes, label):
    import matplotlib.pyplot as plt

    fig = sweep_figure(_rows([2.0, 5.0, 10.0], repeat), "gains.Gamma", other_axes=other_axes)
    labels = fig.axes[0].get_legend_handles_labels()[1]
    plt.close(fig)
    assert labels == ["ok points", label]
