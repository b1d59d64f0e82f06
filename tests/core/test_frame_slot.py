"""The camera's hand-over to the slave's loop (slave/node.py ``FrameSlot``): shared memory, nobody waits, a torn
copy is never published, every message is either taken whole or counted as overwritten."""

from __future__ import annotations

import hashlib
import multiprocessing as mp
import time

from slave.node import FrameSlot

N = 1500


def _message(i: int) -> bytes:
    body = bytes((i * 7 + k) % 251 for k in range(20_000 + (i * 997) % 30_000))
    return i.to_bytes(4, "little") + hashlib.sha256(body).digest() + body


def _whole(m: bytes) -> bool:
    return hashlib.sha256(m[36:]).digest() == m[4:36]


def _writer(slot, n):
    for i in range(n):
        slot.write(_message(i))
        time.sleep(0.0003)  # ~100x the camera's 30 frames/s: the reader often copies while a write goes on


def test_every_message_is_taken_whole_or_counted_as_overwritten():
    ctx = mp.get_context("spawn")
    slot = FrameSlot(ctx, 64 * 1024)
    p = ctx.Process(target=_writer, args=(slot, N))
    p.start()
    taken = []
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        m = slot.take()
        if m is not None:
            taken.append(m)
        elif not p.is_alive() and slot.head[0] == 2 * N:
            if slot.take() is None:  # the last one is in, or was taken
                break
        time.sleep(0.0002)
    p.join(5.0)
    idx = [int.from_bytes(m[:4], "little") for m in taken]
    assert all(_whole(m) for m in taken)  # no torn copy was ever handed out
    assert idx == sorted(set(idx)) and idx[-1] == N - 1  # in order, none twice, the newest last
    assert len(taken) + slot.skipped == N, (len(taken), slot.skipped, slot.torn)


def test_a_copy_that_does_not_match_its_crc_or_a_write_in_progress_is_refused():
    slot = FrameSlot(mp.get_context("spawn"), 1024)
    assert slot.take() is None  # nothing written yet
    assert slot.write(b"a" * 100)
    slot.head[0] += 1  # a write in progress (odd count)
    assert slot.take() is None and slot.torn == 0
    slot.head[0] += 1
    slot._view()[0:1] = b"b"  # the bytes changed under the header: torn
    assert slot.take() is None and slot.torn == 1
    # the two writes never taken whole (the first, and the one torn) are counted overwritten
    assert slot.write(b"c" * 10) and slot.take() == b"c" * 10 and slot.skipped == 2
    assert slot.take() is None  # taken once only
    assert not slot.write(b"d" * 2000)  # larger than the slot: not written
