"""Stop a robot whose bridge died.

The e-puck firmware has no watchdog: a bridge killed with SIGKILL leaves its robot at its last
speed. Whoever owns the run (the orchestrator, or a fleet sibling) notices the death and calls
:func:`stop_robot` on the robot's device. The dead bridge may have left the robot's parser in any
state (in the middle of a binary chain or of an ASCII line); the recovery burst of the protocol
(:func:`epuck_bridge.protocol.recovery_burst`) converges from all of them and sets the wheel rates
to 0 in ASCII, and the robot's echo ``e,0,0`` confirms it.

Command line: ``python -m epuck_bridge.deadman DEVICE [DEVICE ...]`` stops each robot.
"""

from __future__ import annotations

import sys
import time

from epuck_bridge.client import EpuckClient, LinkError, ReplyTimeoutError, open_transport


def stop_robot(device: str, timeout: float = 0.3) -> None:
    """Open ``device`` (a tty or pty path, ``bt:MAC`` or ``tcp:HOST:PORT``), stop the wheels from
    whatever state the robot's parser is in, and return once the robot confirmed it.

    Args:
        timeout: how long [s] the robot may take to confirm; opening an rfcomm tty of a robot that
            is off can block longer (the kernel's connect).

    Raises:
        LinkError: the device cannot be opened or written, or the robot did not confirm the stop
            within ``timeout`` (it was written all the same, twice: a robot that hears obeys).
    """
    if not timeout > 0:
        raise ValueError(f'timeout must be positive, got {timeout}')
    start = time.monotonic()
    try:
        transport = open_transport(device, open_timeout=max(timeout, 1.0))
    except LinkError as exc:
        raise LinkError(f'cannot stop the robot on {device}: {exc}') from None
    try:
        left = max(0.01, timeout - (time.monotonic() - start))
        EpuckClient(transport, reply_timeout=left).resync(0, 0)
    except ReplyTimeoutError as exc:
        raise LinkError(f'{device}: stop written, but the robot did not confirm it within {timeout:.2f} s '
                        f'({exc})') from None
    except LinkError as exc:
        raise LinkError(f'cannot stop the robot on {device}: {exc}') from None
    finally:
        transport.close()


def main(argv: list[str] | None = None) -> int:
    devices = list(sys.argv[1:] if argv is None else argv)
    usage = 'usage: python -m epuck_bridge.deadman DEVICE [DEVICE ...]'
    if '-h' in devices or '--help' in devices:
        print(f'{usage}\n\n{__doc__}')
        return 0
    if not devices:
        print(usage, file=sys.stderr)
        return 2
    failed = 0
    for device in devices:
        try:
            stop_robot(device, timeout=1.0)
            print(f'{device}: stopped')
        except LinkError as exc:
            print(f'{device}: {exc}', file=sys.stderr)
            failed += 1
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
