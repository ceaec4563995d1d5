"""One ROS 2 "node" over a clusterspace :class:`~transport.bridge.Node`: :class:`RosLink`.

It speaks rmw_zenoh's (or zenoh-bridge-ros2dds's) wire format from :mod:`transport.ros2`:
the data keys, the graph tokens and the attachment of every published sample.
"""

from __future__ import annotations

import time
from typing import Literal

from transport.bridge import Node
from transport.callbacks import AttachedHandler
from transport.exceptions import ConfigError
from transport.ros2 import (
    KEY_FORMATS,
    KeyFormat,
    data_key,
    encode_attachment,
    gid_of,
    liveliness_key,
    node_liveliness_key,
    qualified_topic,
)

__all__ = ["RosLink"]


class RosLink:
    """One ROS 2 "node" on a :class:`~transport.bridge.Node`: a publisher and a subscription.

    Declares the graph tokens (rmw_zenoh format only), publishes with rmw_zenoh's attachment
    and hands each received sample's bytes and attachment to a handler.

    Parameters
    ----------
    node : Node
        An open node.
    key_format : {"rmw_zenoh", "bridge"}
    domain_id : int
    node_name : str
        The ROS node name shown by ``ros2 node list`` (its namespace is ``namespace``).
    namespace : str
        The robot's namespace (``"robot1"``), also the node's.
    bridge_prefix : str
        zenoh-bridge-ros2dds's namespace.
    """

    def __init__(self, node: Node, *, key_format: KeyFormat, domain_id: int, node_name: str,
                 namespace: str, bridge_prefix: str = "") -> None:
        if key_format not in KEY_FORMATS:
            raise ConfigError(f"key format: expected one of {list(KEY_FORMATS)}, got "
                              f"{key_format!r}")
        self.node = node
        self.key_format: KeyFormat = key_format
        self.domain_id = int(domain_id)
        self.node_name = node_name
        self.namespace = "/" + namespace.strip("/") if namespace.strip("/") else "/"
        self.bridge_prefix = bridge_prefix
        self._entities = 0
        self._seq: dict[str, int] = {}
        self._gid: dict[str, bytes] = {}
        self.zid = node.zid
        if key_format == "rmw_zenoh":
            node.declare_token(node_liveliness_key(self.domain_id, self.zid, 0, self.namespace,
                                                   node_name))

    def _token(self, kind: Literal["MP", "MS"], topic: str, msgtype: str) -> str:
        self._entities += 1
        return liveliness_key(self.domain_id, self.zid, 0, self._entities, kind,
                              self.namespace, self.node_name, topic, msgtype)

    def key(self, topic: str, msgtype: str) -> str:
        """The data key of ``topic`` (relative to the namespace, or absolute)."""
        fq = qualified_topic(self.namespace, topic)
        return data_key(self.key_format, self.domain_id, fq, msgtype, self.bridge_prefix)

    def advertise(self, topic: str, msgtype: str) -> str:
        """Declare a publisher of ``topic``; returns its data key."""
        key = self.key(topic, msgtype)
        self.node.declare_publisher(key)
        token = self._token("MP", qualified_topic(self.namespace, topic), msgtype)
        if self.key_format == "rmw_zenoh":
            self.node.declare_token(token)
        self._seq[key], self._gid[key] = 0, gid_of(token)
        return key

    def publish(self, key: str, payload: bytes) -> None:
        """Publish CDR ``payload`` on an advertised ``key`` (with the attachment under
        rmw_zenoh's format)."""
        if self.key_format == "bridge":
            self.node.publish(key, payload)
            return
        self._seq[key] += 1
        att = encode_attachment(self._seq[key], time.time_ns(), self._gid[key])
        self.node.publish(key, payload, attachment=att)

    def subscribe(self, topic: str, msgtype: str, handler: AttachedHandler) -> str:
        """Subscribe ``handler(key, payload, attachment, t_recv)`` to ``topic``; returns its
        data key."""
        key = self.key(topic, msgtype)
        self.node.subscribe_attached(key, handler)
        token = self._token("MS", qualified_topic(self.namespace, topic), msgtype)
        if self.key_format == "rmw_zenoh":
            self.node.declare_token(token)
        return key
