"""stereopipe.signals.deferred_signals: a signal inside the block is held and delivered after it, from
the main thread's own code; the handlers come back; ignored signals stay ignored."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from stereopipe.signals import deferred_signals


@pytest.fixture()
def handlers():
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, h in saved.items():
        signal.signal(s, h)


def _terminated(signum, frame):  # the CLI's SIGTERM handler
    raise SystemExit(128 + signum)


def test_a_signal_inside_the_block_is_raised_after_it(handlers):
    signal.signal(signal.SIGTERM, _terminated)
    reached_end = False
    with pytest.raises(SystemExit) as exc, deferred_signals():
        signal.raise_signal(signal.SIGTERM)
        time.sleep(0.01)  # the handler has run by now: it must not have raised here
        reached_end = True
    assert reached_end and exc.value.code == 143
    assert signal.getsignal(signal.SIGTERM) is _terminated


def test_sigint_becomes_a_keyboard_interrupt_after_the_block(handlers):
    signal.signal(signal.SIGINT, signal.default_int_handler)
    steps = []
    with pytest.raises(KeyboardInterrupt), deferred_signals():
        signal.raise_signal(signal.SIGINT)
        steps.append("after the signal")
    assert steps == ["after the signal"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_signal_sent_through_another_thread_is_held_too(handlers):
    signal.signal(signal.SIGTERM, _terminated)
    go = threading.Event()
    sender = threading.Thread(target=lambda: (go.wait(), os.kill(os.getpid(), signal.SIGTERM)))
    sender.start()  # started before the block: a thread with the signal unblocked, where the kernel can deliver it
    steps = []
    with pytest.raises(SystemExit), deferred_signals():
        go.set()
        sender.join()
        for _ in range(100):  # give the main thread bytecode to run the (holding) handler in
            time.sleep(0.001)
        steps.append("end of the block")
    assert steps == ["end of the block"]


def test_no_signal_restores_the_handlers_and_ignored_stays_ignored(handlers):
    signal.signal(signal.SIGTERM, _terminated)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with deferred_signals():
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        assert signal.getsignal(signal.SIGTERM) is not _terminated
        signal.raise_signal(signal.SIGINT)  # ignored: nothing happens, now or after
    assert signal.getsignal(signal.SIGTERM) is _terminated
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN


def test_outside_the_main_thread_it_does_nothing(handlers):
    seen = []

    def body():
        with deferred_signals():
            seen.append(signal.getsignal(signal.SIGTERM))

    signal.signal(signal.SIGTERM, _terminated)
    t = threading.Thread(target=body)
    t.start()
    t.join()
    assert seen == [_terminated]
