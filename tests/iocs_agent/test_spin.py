"""The node processes' executor choice and signal handling (iocs_agent.spin)."""

import signal

import pytest

from iocs_agent.spin import StopSignals, executor_kind


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_a_signal_is_kept_until_check_raises_it(sig):
    before = signal.getsignal(sig)
    with StopSignals() as stop:
        signal.raise_signal(sig)  # the handler runs here, and must not raise
        assert stop() and stop.received == sig
        with pytest.raises(KeyboardInterrupt):
            stop.check()
    assert signal.getsignal(sig) is before


def test_check_does_nothing_without_a_signal():
    with StopSignals() as stop:
        stop.check()
        assert not stop()


def test_raise_at_once_raises_from_the_handler():
    with StopSignals(raise_at_once=True) as stop:
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGINT)
        assert stop.received == signal.SIGINT


def test_an_unknown_executor_is_refused():
    assert executor_kind({}) == 'single'
    assert executor_kind({'IOCS_EXECUTOR': 'waitset'}) == 'waitset'
    with pytest.raises(ValueError, match='IOCS_EXECUTOR=.*must be one of'):
        executor_kind({'IOCS_EXECUTOR': 'fast'})
