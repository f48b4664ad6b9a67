"""The replay memory (agents/replay.py): ring order, broadcast fields, sampling, state round trip."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from uavbs_marl.agents.replay import ReplayMemory

FIELDS = {"obs": ((2, 3), torch.float32), "act": ((2,), torch.int64), "done": ((), torch.float32)}


def fill(memory, start, n):
    """n rows whose obs entries all equal their row number (start, start + 1, ...)."""
    rows = np.arange(start, start + n)
    memory.add(obs=np.repeat(rows, 6).reshape(n, 2, 3).astype(np.float32),
               act=np.stack([rows, -rows], axis=1), done=start + n >= 10)


def test_rows_wrap_around_the_ring_and_the_oldest_are_overwritten():
    m = ReplayMemory(7, FIELDS, torch.device("cpu"))
    fill(m, 0, 4)
    assert len(m) == 4 and m.ptr == 4
    fill(m, 4, 4)  # rows 4..7: 7 goes to slot 0, over row 0
    assert len(m) == 7 and m.ptr == 1
    np.testing.assert_array_equal(m.data["obs"][:, 0, 0].numpy(), [7, 1, 2, 3, 4, 5, 6])
    np.testing.assert_array_equal(m.data["act"][:, 1].numpy(), [-7, -1, -2, -3, -4, -5, -6])
    assert m.data["act"].dtype == torch.int64
    fill(m, 8, 2)  # a scalar done is broadcast to every row of the call
    np.testing.assert_array_equal(m.data["done"].numpy(), [0, 1, 1, 0, 0, 0, 0])


def test_sampling_is_uniform_over_stored_rows_and_follows_the_generator():
    m = ReplayMemory(100, FIELDS, torch.device("cpu"))
    fill(m, 0, 30)
    a = m.sample(4000, torch.Generator().manual_seed(1))
    b = m.sample(4000, torch.Generator().manual_seed(1))
    assert all(torch.equal(a[k], b[k]) for k in a)
    rows = a["obs"][:, 0, 0].numpy()
    assert set(np.unique(rows)) == set(range(30))  # never an empty slot
    assert np.bincount(rows.astype(int)).min() > 4000 / 30 / 2
    np.testing.assert_array_equal(a["act"][:, 0].numpy(), rows)  # the fields of one row stay together
    with pytest.raises(ValueError, match="empty"):
        ReplayMemory(5, FIELDS, torch.device("cpu")).sample(1, torch.Generator())


def test_state_round_trip_continues_exactly_and_bad_states_are_refused():
    m = ReplayMemory(7, FIELDS, torch.device("cpu"))
    fill(m, 0, 9)
    copy = ReplayMemory(7, FIELDS, torch.device("cpu"))
    copy.load_state_dict(m.state_dict())
    for mem in (m, copy):
        fill(mem, 9, 3)
    assert (copy.ptr, len(copy)) == (m.ptr, len(m))
    assert all(torch.equal(m.data[k], copy.data[k]) for k in FIELDS)
    with pytest.raises(ValueError, match="exactly the fields"):
        m.add(obs=np.zeros((1, 2, 3)), act=np.zeros((1, 2), dtype=np.int64))
    with pytest.raises(ValueError, match="capacity"):
        ReplayMemory(3, FIELDS, torch.device("cpu")).load_state_dict(m.state_dict())
    bad = m.state_dict()
    bad["obs"] = bad["obs"][:, :1]
    with pytest.raises(ValueError, match="'obs' has shape"):
        copy.load_state_dict(bad)
    with pytest.raises(ValueError, match="lacks act"):
        copy.load_state_dict({k: v for k, v in m.state_dict().items() if k != "act"})
