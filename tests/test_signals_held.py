"""A commit is never cut by a stop signal (issue 24): signals sent while a run's files move
into its folder wait for the move, then act.

A run interrupted once could be cut again in its commit by the signal that
:func:`formlearn_sym.interrupts._resend` sends a moment after the first (a signal that arrived
inside CasADi's wrappers): the folder was left half-moved, without its summary.json, until
the next run finished the journalled commit."""

from __future__ import annotations

import os
import signal
import threading

import pytest

from formlearn_sym.interrupts import signals_held
from formlearn_sym.outdir import commit_run_set, new_staging_dir

pytestmark = pytest.mark.skipif(not hasattr(signal, "SIGTERM"), reason="POSIX signals")


@pytest.fixture
def recorder():
    got: list[int] = []
    old = signal.signal(signal.SIGTERM, lambda s, f: got.append(s))
    yield got
    signal.signal(signal.SIGTERM, old)


@pytest.mark.parametrize("sender", ["main", "thread"])
def test_a_signal_inside_the_block_acts_after_it(recorder, sender):
    with signals_held():
        if sender == "main":
            os.kill(os.getpid(), signal.SIGTERM)
        else:  # a process-directed signal from another thread, as the resend timer sends it
            t = threading.Thread(target=os.kill, args=(os.getpid(), signal.SIGTERM))
            t.start()
            t.join()
        for _ in range(1000):  # give the handler every chance to run inside the block
            pass
        assert recorder == []
    assert recorder == [signal.SIGTERM]  # raised again once the block ended
    assert signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL  # the handler is back


def test_the_commit_completes_before_a_signal_sent_during_it(tmp_path, monkeypatch):
    out = tmp_path / "R"
    out.mkdir()
    (out / "summary.json").write_text('{"status": "ok"}')
    stage = new_staging_dir(out)
    for name in ("scenario.json", "summary.json", "results.npz"):
        (stage / name).write_text(name)
    real_replace = os.replace
    calls = []

    def replace(a, b):  # a signal arrives while the first file moves
        if not calls:
            os.kill(os.getpid(), signal.SIGTERM)
        calls.append(b)
        real_replace(a, b)

    def interrupt(signum, frame):  # what the command's own handler does: raise at once
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, interrupt)
    monkeypatch.setattr(os, "replace", replace)
    try:
        with pytest.raises(KeyboardInterrupt):  # the signal still ends the command ...
            commit_run_set(out, stage, ["scenario.json", "summary.json", "results.npz"],
                           previous="move")
    finally:
        monkeypatch.setattr(os, "replace", real_replace)
        signal.signal(signal.SIGTERM, old)
    # ... once the whole new set is in and the commit's journal is gone
    assert (out / "summary.json").read_text() == "summary.json"
    assert (out / "results.npz").read_text() == "results.npz"
    assert (out / "previous" / "summary.json").read_text() == '{"status": "ok"}'
    assert not (out / ".formlearn-commit.json").exists()
