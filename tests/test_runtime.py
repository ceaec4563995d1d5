"""Zenoh's thread pools of each kind of process (transport.config): what a robot agent and a
router set, and that a ``ZENOH_RUNTIME`` the user set stands. The threads a session then runs
are counted in tests/test_transport.py."""

from __future__ import annotations

import os

import pytest

from transport.config import ROUTER_RUNTIME, SMALL_RUNTIME, use_router_runtime, use_small_runtime


@pytest.mark.parametrize(("use", "spec"), [(use_small_runtime, SMALL_RUNTIME),
                                           (use_router_runtime, ROUTER_RUNTIME)])
def test_each_process_sizes_its_pools_unless_the_user_did(monkeypatch: pytest.MonkeyPatch,
                                                          use, spec) -> None:
    monkeypatch.delenv("ZENOH_RUNTIME", raising=False)
    assert use() and os.environ["ZENOH_RUNTIME"] == spec
    monkeypatch.setenv("ZENOH_RUNTIME", "()")
    assert not use() and os.environ["ZENOH_RUNTIME"] == "()"


def test_a_closing_link_cannot_take_the_only_thread() -> None:
    """Closing a TCP link blocks a thread while it holds unacknowledged data (Zenoh's
    SO_LINGER): an agent's application pool, which takes the receive work, and a router's
    receive pool have more than one."""
    assert "app: (worker_threads: 2)" in SMALL_RUNTIME and "rx: (handover: app)" in SMALL_RUNTIME
    assert "rx: (worker_threads: 8)" in ROUTER_RUNTIME
