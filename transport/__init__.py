"""clusterspace transport: Zenoh sessions, key expressions and the messages on the wire.

This is the only package of clusterspace that imports ``zenoh``. Every robot, the centralized
controller and the supervisor are separate OS processes; each opens one Zenoh session through
a :class:`Node` and exchanges msgpack messages with the others.

Modules
-------
``messages``     the message dataclasses (:class:`State`, :class:`TrajectoryMsg`...), kinds
``validation``   the strict field rules every message is checked against
``codec``        the msgpack wire codec (:func:`encode`, :func:`decode`), :class:`RejectCounter`
``jsonform``     the JSON form of the messages and its JSON Schema, for the recording
``keys``         the key expressions of a fleet (:class:`FleetKeys`)
``config``       :class:`SessionSettings` and the ``zenoh.Config`` they build
``flags``        the session's command-line flags (:func:`add_session_args`)
``security``     mutual TLS and the identities of a secure fleet (``--secure``)
``access``       what each identity may do: the router's access rules (``--secure``)
``events``       events bound to their sender's key
``session``      a session's life cycle from asyncio: open, close, exit hook
``bridge``       :class:`Node`: publishing, subscribing and liveliness on a session
``callbacks``    the Zenoh-thread callbacks of the subscriptions, the handler types
``mailbox``      a polled :class:`~transport.mailbox.Mailbox` of one key's samples
``stats``        :class:`NodeStats`, a node's counters
``threadstate``  keeping the Python thread state of Zenoh's receiving threads
``ros2``         rmw_zenoh's wire format for ROS 2 ``cmd_vel`` and ``odom``
``roslink``      :class:`~transport.roslink.RosLink`, one ROS 2 node over a :class:`Node`
``exceptions``   :class:`TransportError`, :class:`ConfigError`, :class:`MessageError`

Sessions
--------
By default a process is a Zenoh *peer* listening on a free loopback port
(``tcp/127.0.0.1:0``) with multicast scouting off. Give it one or more seeds with
``--connect tcp/127.0.0.1:PORT``; gossip scouting then joins all peers into a full mesh, and a
seed that starts late is retried every 0.1-1 s. Across machines, or for many processes, run
one process with ``--mode router --listen tcp/HOST:PORT`` and the others with
``--mode client --connect tcp/HOST:PORT``. ``--lease-ms`` (default 500) bounds how long a hung
process keeps looking alive; a killed one is noticed at once. ``--config FILE`` starts from a
Zenoh JSON5 configuration file (the flags override the keys they set).

Key expressions
---------------
Everything of one fleet lives under ``clusterspace/<fleet>`` (:class:`FleetKeys`)::

    clusterspace/<fleet>/robot/<id>/state    State     robot <id>, at its control rate
    clusterspace/<fleet>/robot/<id>/cmd      Command   centralized controller -> robot <id>
    clusterspace/<fleet>/robot/<id>/alive    liveliness token of robot <id>
    clusterspace/<fleet>/robot/<id>/events   Event       robot <id> (robot = <id>) -> recorder
    clusterspace/<fleet>/controller/alive    liveliness token of the centralized controller
    clusterspace/<fleet>/controller/events   Event       controller (robot = nil)
    clusterspace/<fleet>/supervisor/alive    liveliness token of the supervisor
    clusterspace/<fleet>/supervisor/events   Event       supervisor (robot = nil): finished,
                                                         inject_accepted / inject_refused
    clusterspace/<fleet>/trajectory          TrajectoryMsg  supervisor -> leaders / controller
    clusterspace/<fleet>/shape               Shape       supervisor -> controllers
    clusterspace/<fleet>/clock               Event       ping, supervisor -> all (each answers
                                                         with a pong on its own events key)
    clusterspace/<fleet>/inject              TrajectoryMsg or Shape requested at run time;
                                             the supervisor checks and relays it

A robot subscribes only to the state keys of the robots its controller block depends on (its
leader, its graph neighbours); the centralized controller subscribes to
``clusterspace/<fleet>/robot/*/state``; a recorder to ``clusterspace/<fleet>/**``. Every event
is on its sender's key, and a receiver takes the sender from the key (:mod:`transport.events`):
an event whose ``robot`` disagrees with its key is rejected (``id_mismatch``).

Messages
--------
Each payload is one msgpack map ``{"v": 1, "k": <kind>, <field>: <value>, ...}`` with the
schema version ``v`` (:data:`SCHEMA_VERSION`), the kind ``k`` and the fields by name. Times
are ``time.time()`` seconds of the sender; vectors are arrays of exactly 3 floats
``(x, y, theta)`` in metres and radians (velocities likewise, per second).

``state`` (:class:`State`)
    ``id`` (int >= 0), ``seq`` (int >= 0), ``t`` (send time), ``pose`` [x, y, th],
    ``vel`` [xdot, ydot, thdot], ``src`` (provenance map or nil), ``role`` (str).
    ``src`` = ``{"leader": id, "leader_seq": seq, "origin": t}`` names the leader state the
    robot's command was computed from and the send time at the root of the leader chain, so
    ``t - src.origin`` is the lag accumulated along the chain, hop by hop.
``cmd`` (:class:`Command`)
    ``id``, ``seq``, ``t``, ``vel`` [xdot, ydot, thdot], ``origin`` (oldest send time of the
    states the command was computed from).
``traj`` (:class:`TrajectoryMsg`)
    ``rev`` (int >= 0), ``t0`` (start time), ``spec`` (map of str to int, float, str, bool,
    list of numbers or list of lists of numbers).
``shape`` (:class:`Shape`)
    ``rev``, ``t``, ``values`` (map of cluster variable name to float), ``ramp`` (seconds,
    >= 0).
``event`` (:class:`Event`)
    ``t``, ``what`` (nonempty str), ``robot`` (int or nil), ``detail`` (JSON-like map).

Receivers decode with :func:`decode`, which rejects anything malformed with a
:class:`MessageError` whose ``reason`` is one of :data:`REJECT_REASONS` (``msgpack``,
``too_large`` above :data:`MAX_MESSAGE_BYTES`, ``not_a_map``, ``version``, ``kind``,
``missing``, ``type``, ``non_finite``, ``value``, ``id_mismatch``); count those with a
:class:`RejectCounter`. Fields with a default may be absent; unknown fields are refused.
:func:`to_jsonable` and :func:`json_schema` give the JSON form and its JSON Schema, for
recording.
"""

from __future__ import annotations

from transport.bridge import Node
from transport.callbacks import DataHandler, LivelinessHandler
from transport.codec import RejectCounter, decode, encode
from transport.config import SessionSettings, build_config, free_port
from transport.exceptions import REJECT_REASONS, ConfigError, MessageError, TransportError
from transport.flags import add_session_args, settings_from_args
from transport.jsonform import json_schema, to_jsonable
from transport.keys import FleetKeys
from transport.messages import (
    KINDS,
    MAX_MESSAGE_BYTES,
    SCHEMA_VERSION,
    Command,
    Event,
    Message,
    Provenance,
    Shape,
    State,
    TrajectoryMsg,
    Vec3,
    kind_of,
)
from transport.stats import NodeStats

__all__ = [
    "KINDS",
    "MAX_MESSAGE_BYTES",
    "REJECT_REASONS",
    "SCHEMA_VERSION",
    "Command",
    "ConfigError",
    "DataHandler",
    "Event",
    "FleetKeys",
    "LivelinessHandler",
    "Message",
    "MessageError",
    "Node",
    "NodeStats",
    "Provenance",
    "RejectCounter",
    "SessionSettings",
    "Shape",
    "State",
    "TrajectoryMsg",
    "TransportError",
    "Vec3",
    "add_session_args",
    "build_config",
    "decode",
    "encode",
    "free_port",
    "json_schema",
    "kind_of",
    "settings_from_args",
    "to_jsonable",
]
