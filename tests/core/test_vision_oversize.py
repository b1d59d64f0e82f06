"""The master's vision worker refuses an oversized frame by its length, before any copy (issue 13, leftover (b)).

Before: ``VisionWorker.callback`` copied every payload (``ZBytes.to_bytes``) into its ring and the decoder refused
it by size afterwards: a frame up to what Zenoh delivers was copied first. The payload here is a real
``zenoh.ZBytes``; tracemalloc sees the copy the callback makes, if it makes one.
"""

from __future__ import annotations

import tracemalloc
from types import SimpleNamespace

import pytest

from common import wire
from common.app import build
from common.app import scenario as scenario_mod
from master.vision_worker import VisionWorker

zenoh = pytest.importorskip("zenoh")


def _peak_bytes(fn) -> int:
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_an_oversized_frame_is_counted_and_never_copied_and_a_frame_within_the_limit_is_offered():
    master, _ = build.master_from(scenario_mod.load("paper", {}))
    vw = VisionWorker(master.vm, mode="thread")  # not started: the callback alone
    limit = wire.MAX_PAYLOAD_BYTES["frame"]
    big = SimpleNamespace(payload=zenoh.ZBytes(b"\xff" * (3 * limit)))
    peak = _peak_bytes(lambda: vw.callback(big))
    assert peak < limit // 16, peak  # nothing near the payload's size was allocated (a copy: 3 x the limit)
    assert vw.oversize == 1 and vw.frames_rx == 1 and vw._slot is None
    s = vw.summary()
    assert s["oversize"] == 1 and s["wire_rejected"] == 1 and s["wire_rejected"] + s["ring_dropped"] == s["frames_rx"]
    just = SimpleNamespace(payload=zenoh.ZBytes(b"\x00" * limit))  # at the limit: offered (the decoder judges it)
    vw.callback(just)
    assert vw.oversize == 1 and vw.frames_rx == 2 and vw._slot is not None and len(vw._slot[1]) == limit
