"""A stand-in for a robot agent's node in unit tests of its logic: real mailboxes, no session,
and the events it would publish kept in a list. Never proof that the system works: the
integration tests use real Zenoh."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from transport.mailbox import Mailbox
from transport.stats import NodeStats

__all__ = ["FakeNode"]


class FakeNode:
    """What the agent calls on its node: real mailboxes, no session."""

    def __init__(self) -> None:
        self.lock = threading.RLock()
        self.stats = NodeStats()
        self.boxes: dict[str, Mailbox] = {}
        self.subscriptions: list[str] = []
        self.published: list[tuple[str, bytes]] = []

    def mailbox(self, key: str, size: int = 32) -> Mailbox:
        self.boxes[key] = Mailbox(key, self.stats, size)
        return self.boxes[key]

    def unsubscribe(self, key: str) -> bool:
        return self.boxes.pop(key, None) is not None

    def publish(self, key: str, payload: bytes) -> None:
        self.published.append((key, payload))

    def call_soon(self, fn: Callable[[], Any]) -> None:
        fn()
