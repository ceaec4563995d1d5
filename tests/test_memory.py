"""agents.core.memory: a trim gives freed heap pages back to the system (real glibc, this
process)."""

from __future__ import annotations

import platform

import pytest

from agents.core.memory import trim


def _rss_anon_kb() -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("RssAnon:"):
                return int(line.split()[1])
    raise AssertionError("no RssAnon in /proc/self/status")


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="malloc_trim is glibc's")
def test_trim_returns_the_pages_of_freed_blocks_below_a_live_one() -> None:
    trim()
    blocks = [bytes(2000) for _ in range(10_000)]  # 20 MB of malloc'ed blocks (> 512 B each)
    keep = bytes(2000)  # allocated last: the heap cannot shrink from its top by itself
    del blocks
    before = _rss_anon_kb()
    assert trim() is True
    after = _rss_anon_kb()
    assert before - after > 10_000, (before, after)
    assert len(keep) == 2000
