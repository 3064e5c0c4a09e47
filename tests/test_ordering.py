"""The next-seq gate that keeps training frames in seq order across restarts."""

from services.common.ordering import InOrder, digest_of


def test_in_order_frames_pass_straight_through() -> None:
    buf: InOrder[str] = InOrder()
    assert [buf.push(i, f"f{i}") for i in range(3)] == [["f0"], ["f1"], ["f2"]]
    assert not buf.gap


def test_a_frame_from_the_future_is_dropped_and_marks_a_gap() -> None:
    buf: InOrder[int] = InOrder(next_seq=10)
    assert buf.push(60, 60, final=True) == []
    assert buf.gap and buf.ahead == 1 and buf.next_seq == 10
    # The replay (or the live stream) brings the real frames in order; none is skipped.
    assert [buf.push(s, s) for s in range(10, 13)] == [[10], [11], [12]]
    assert buf.push(60, 60) == [] and buf.ahead == 2  # still not the next one


def test_the_gap_ends_once_passed_or_once_a_replay_is_accepted() -> None:
    buf: InOrder[int] = InOrder(next_seq=5)
    buf.push(7, 7)
    assert buf.gap
    buf.push(5, 5), buf.push(6, 6), buf.push(7, 7)
    assert not buf.gap and buf.next_seq == 8
    buf.push(10**12, 0)
    assert buf.gap
    buf.filled()  # the simulator answered the replay: what it publishes comes in order
    assert not buf.gap and buf.next_seq == 8


def test_duplicates_are_dropped_and_a_different_one_is_a_conflict() -> None:
    buf: InOrder[int] = InOrder(next_seq=5)
    assert buf.offer(5, digest_of(b"five")) == "taken"
    assert buf.offer(5, digest_of(b"five")) == "duplicate"
    assert buf.offer(5, digest_of(b"forged")) == "conflict"
    assert buf.offer(3) == "duplicate"  # before what we know: nothing to compare with
    assert (buf.duplicates, buf.conflicts, buf.next_seq) == (2, 1, 6)


def test_after_a_refused_replay_the_next_non_final_frame_is_taken() -> None:
    buf: InOrder[str] = InOrder(next_seq=3)
    assert buf.push(9, "x") == []
    buf.resync()
    assert not buf.gap
    assert buf.push(20, "forged final", final=True) == []  # a pending frame is never final
    assert buf.push(9, "pending") == ["pending"]
    assert buf.next_seq == 10 and buf.resynced == 1
    assert buf.push(12, "later") == []  # resynced once; ahead again is a gap again
    assert buf.gap


def test_stats_name_the_counts() -> None:
    buf: InOrder[int] = InOrder()
    buf.push(1, 1)
    assert buf.stats() == {"frames_ahead": 1, "duplicate_frames": 0,
                           "conflicting_duplicates": 0, "resynced": 0}  # fmt: skip
