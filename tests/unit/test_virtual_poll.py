"""The virtual loop polls its descriptors every few rounds while callbacks are ready, and before every jump."""

from __future__ import annotations

import socket

from mecflight.bridge.virtual import VirtualTimeLoop, _JumpSelector


def test_a_ready_descriptor_is_served_within_a_poll_period_of_a_busy_loop():
    loop = VirtualTimeLoop()
    a, b = socket.socketpair()
    rounds, served_at = [0], []
    try:
        a.setblocking(False)
        loop.add_reader(a.fileno(), lambda: (a.recv(16), served_at.append(rounds[0])))

        def busy() -> None:  # always one callback ready: the loop never waits
            rounds[0] += 1
            if rounds[0] < 1000:
                loop.call_soon(busy)
            else:
                loop.stop()

        loop.call_soon(busy)
        b.send(b"x")
        loop.run_forever()
    finally:
        loop.remove_reader(a.fileno())
        loop.close()
        a.close()
        b.close()
    assert served_at and served_at[0] <= _JumpSelector.POLL_EVERY + 1


def test_time_jumps_still_poll_first():
    loop = VirtualTimeLoop()
    a, b = socket.socketpair()
    seen = []
    try:
        a.setblocking(False)
        loop.add_reader(a.fileno(), lambda: seen.append(("read", loop.time(), a.recv(16))))
        loop.call_later(5.0, lambda: (seen.append(("timer", loop.time())), loop.stop()))
        b.send(b"y")
        loop.run_forever()
    finally:
        loop.remove_reader(a.fileno())
        loop.close()
        a.close()
        b.close()
    assert seen == [("read", 0.0, b"y"), ("timer", 5.0)]
