"""The links' inboxes are bounded in count and in bytes; overflow drops the oldest and counts it."""

from common.link import LocalLink


def test_inbox_bounded_by_count_drops_the_oldest():
    link = LocalLink(max_pending=3)
    for i in range(5):
        link.put_transitions("a", bytes([i]))
    assert link.dropped == 2
    assert [p for _, p in link.take_transitions(10)] == [bytes([2]), bytes([3]), bytes([4])]


def test_inbox_bounded_by_bytes_drops_the_oldest_but_keeps_the_newest():
    link = LocalLink(max_pending=100, max_bytes=1000)
    for i in range(5):
        link.put_transitions("a", bytes([i]) * 400)
    assert link.transitions.bytes <= 1000 and link.dropped == 3
    assert [p[0] for _, p in link.take_transitions(10)] == [3, 4]
    assert link.transitions.bytes == 0
    link.put_transitions("a", b"x" * 5000)  # one payload larger than the bound is still delivered
    assert [len(p) for _, p in link.take_transitions(10)] == [5000]
