"""The node's Zenoh mailbox (common/shell/zenoh_session.py ``Inbox``) without Zenoh: its byte budget and full queue."""

from __future__ import annotations

from common.shell.zenoh_session import Inbox


class _Payload:
    def __init__(self, b: bytes):
        self.b = b

    def __len__(self) -> int:
        return len(self.b)

    def to_bytes(self) -> bytes:
        return self.b


class _Sample:
    def __init__(self, key: str, b: bytes):
        self.key_expr = key
        self.payload = _Payload(b)


def test_payloads_pushed_out_of_a_full_queue_give_their_bytes_back_to_the_budget():
    inbox = Inbox(maxlen=4, clock=lambda: 0.0, budget_s=0.0, max_bytes=1000)
    for i in range(10_000):  # a long run at maxlen: before, every push-out leaked its 100 bytes from the budget
        inbox.callback(_Sample("r/state", bytes([i % 256]) * 100))
    assert inbox.dropped == 10_000 - 4 and inbox.over_budget == 0 and len(inbox) == 4
    got = [p for _t, _k, p in inbox.drain()]
    assert got[-1] == bytes([9_999 % 256]) * 100  # the newest kept, nothing lost beyond what maxlen drops
    inbox.callback(_Sample("r/state", b"x" * 1000))  # the whole budget is available again
    assert inbox.over_budget == 0 and len(inbox) == 1


def test_the_byte_budget_still_refuses_what_does_not_fit():
    inbox = Inbox(maxlen=100, clock=lambda: 0.0, budget_s=0.0, max_bytes=250)
    for _ in range(3):
        inbox.callback(_Sample("r/state", b"y" * 100))
    assert len(inbox) == 2 and inbox.over_budget == 1  # the third would hold 300 bytes
    list(inbox.drain())
    inbox.callback(_Sample("r/state", b"y" * 200))
    assert len(inbox) == 1 and inbox.over_budget == 1
