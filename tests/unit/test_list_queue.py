"""planner.model.ListQueue books as planner.queueing.admit does, float for float."""

import numpy as np
import pytest

from planner.model import ListQueue
from planner.queueing import QueueState, admit

_CAPACITY = 1.2e9


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("shares", [[1.2e9], [0.6e9], [0.4e9], [0.3e9], [0.7e9 / 3], [1.2e9, 0.6e9, 0.4e9, 0.9e9],
                                    [0.3e9, 0.4e9, 2.0e9], [0.4e9] * 9 + [0.5e9]])
def test_list_queue_books_as_admit(seed, shares):
    rng = np.random.default_rng(seed)
    state, queue = QueueState(), ListQueue(_CAPACITY)
    ready = 0.0
    for _ in range(80):
        ready += float(rng.uniform(0.0, 1.5))
        share, work = float(rng.choice(shares)), float(rng.uniform(1e9, 6e9))
        start, finish, state = admit(state, _CAPACITY, ready, share, work)
        assert queue.admit(ready, share, work) == finish
        assert queue.last_start_s == start and tuple(queue.jobs) == state.running


@pytest.mark.parametrize("seed", range(4))
def test_room_is_admits_start_without_waiting(seed):
    """For any state and share, admit's start for a task ready at t is max(t, last start, room_s(share))."""
    rng = np.random.default_rng(seed)
    shares = [1.2e9, 0.6e9, 0.4e9, 0.3e9, 0.9e9]
    state = QueueState()
    for share in shares:  # one share at a time first (the list's counting rule), then mixed
        uniform = QueueState()
        for _ in range(30):
            uniform = admit(uniform, _CAPACITY, float(rng.uniform(0, 30)), share, float(rng.uniform(1e9, 6e9)))[2]
            queue = ListQueue(_CAPACITY, uniform)
            assert queue.uniform_hz == share
            for ready in rng.uniform(0, 40, 3).tolist():
                for other in shares:
                    t = max(max(ready, uniform.last_start_s), queue.room_s(other))
                    assert admit(uniform, _CAPACITY, ready, other, 1e9)[0] == t
    for _ in range(60):
        state = admit(state, _CAPACITY, float(rng.uniform(0, 30)), float(rng.choice(shares)),
                      float(rng.uniform(1e9, 6e9)))[2]
        queue = ListQueue(_CAPACITY, state)
        for share in shares:
            room = queue.room_s(share)
            for ready in rng.uniform(0, 40, 5).tolist():
                t = max(max(ready, state.last_start_s), room)
                assert admit(state, _CAPACITY, ready, share, 1e9)[0] == t


def test_list_queue_starts_from_a_backlog_and_refuses_no_share():
    state = admit(admit(QueueState(), _CAPACITY, 0.0, 0.6e9, 3e9)[2], _CAPACITY, 0.5, 0.6e9, 2e9)[2]
    queue = ListQueue(_CAPACITY, state)
    assert queue.admit(1.0, 0.6e9, 1e9) == admit(state, _CAPACITY, 1.0, 0.6e9, 1e9)[1]
    with pytest.raises(ValueError):
        queue.admit(2.0, 0.0, 1e9)
