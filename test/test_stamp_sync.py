"""StampSync, the nodes' pairing of input topics by header stamp: complete, lost, stale, and a new stream."""

from __future__ import annotations

import pytest

pytest.importorskip("rclpy")
from orbiter_ros.nodes._ros import JUMP_BACK_NS, SKEW_MAX_NS, StampSync

MS = 1_000_000


def test_pairs_by_stamp_and_counts_a_sample_that_never_completes() -> None:
    s = StampSync(2)
    assert s.put(0, 10 * MS, "c10") == []
    assert s.put(0, 11 * MS, "c11") == []
    assert s.put(1, 11 * MS, "p11") == [(11 * MS, ["c11", "p11"])]  # 10 ms never completes: lost
    assert s.lost == 1 and s.lost_stamps == [10 * MS] and s.pending == {} and s.skew is None


def test_a_message_at_or_shortly_before_the_last_sample_is_stale() -> None:
    s = StampSync(1)
    assert s.put(0, 100 * MS, "a") == [(100 * MS, ["a"])]
    assert s.put(0, 100 * MS, "repeat") == []
    assert s.put(0, 100 * MS - JUMP_BACK_NS + 1, "older") == []
    assert s.stale == 2 and s.stale_stamp == 100 * MS - JUMP_BACK_NS + 1 and s.restarts == 0
    assert s.put(0, 101 * MS, "b") == [(101 * MS, ["b"])]


def test_stamps_that_go_back_start_a_new_stream() -> None:
    s = StampSync(2)
    t = 3_000 * MS
    assert s.put(0, t, "c") == [] and s.put(1, t, "p") == [(t, ["c", "p"])]
    assert s.put(0, t + MS, "c_old") == []  # the old stream's last sample: its pressures never come
    back = t - JUMP_BACK_NS
    assert s.put(0, back, "c_new") == []  # the bag played again from its start
    assert s.restarts == 1 and s.jumped_from == t and s.stale == 0
    assert s.lost == 1 and s.lost_stamps == [t + MS]  # the old stream's incomplete sample
    assert s.put(1, back, "p_new") == [(back, ["c_new", "p_new"])]


def test_two_topics_stamped_apart_are_named_at_the_first_sample() -> None:
    s = StampSync(2)
    t = 3_000 * MS
    assert s.put(0, t, "c") == [] and s.put(1, t, "p") == [(t, ["c", "p"])] and s.skew is None
    assert s.put(0, t + MS, "c") == [] and s.put(1, t + MS + 10_000, "p") == []  # 10 us apart: never a pair
    assert s.skew == (1, 0, 10_000, t + MS + 10_000)
    s.skew = None
    assert s.put(0, t + 3 * MS, "c") == [] and s.put(0, t + 4 * MS, "c") == [] and s.skew is None  # one topic
    assert s.put(1, t + 3 * MS + SKEW_MAX_NS, "p") == [] and s.skew is None  # 600 us from the newest: no
