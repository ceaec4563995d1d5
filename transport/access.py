"""What each identity of a secure fleet may do (:class:`Grant`, :func:`fleet_grants`), and
Zenoh's ``access_control`` object of it (:func:`access_control`), default deny.

Every event is on its sender's key (:mod:`transport.events`), and each identity may put only on
its own: ``robot<ID>`` on ``robot/<ID>/events``, ``controller`` on ``controller/events``,
``supervisor`` on ``supervisor/events``. A robot of ROS 2 base (:class:`RosBase`) has a second
identity, ``base<ID>``, for the base's own session (a stand-in, or the real robot's
rmw_zenoh): it may take its ``cmd_vel``, publish its odometry and declare its graph tokens,
nothing else; the robot's agent gets the matching rights.

Zenoh (1.10) checks each message against the rules whose key expression *includes* the
message's: a subscription to ``robot/*/state`` needs a rule on ``robot/*/state`` (or wider),
a rule on ``robot/1/state`` allows only that key. Messages filtered: ``put`` (ingress: from
the identity into the router; egress: from the router to the identity), ``declare_subscriber``,
``liveliness_token``, ``declare_liveliness_subscriber`` and ``liveliness_query``.
:func:`rules_problem` checks that a router's configuration file enforces rules, by loading it
as Zenoh does.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from transport.exceptions import ConfigError
from transport.keys import FleetKeys
from transport.ros2 import (
    ODOM,
    TWIST,
    KeyFormat,
    data_key,
    dds_type_name,
    mangle,
    qualified_topic,
    type_hash,
)
from transport.security import base_identity, check_identity, robot_identity

__all__ = ["Grant", "RosBase", "access_control", "fleet_grants", "ros2_base", "rules_problem"]


@dataclass(frozen=True)
class RosBase:
    """The ROS 2 keys of one robot's base.

    Attributes
    ----------
    cmd_vel, odom : str
        Data keys of its ``cmd_vel`` (Twist, agent -> base) and odometry (base -> agent).
    base_tokens, agent_tokens : tuple of str
        Key expressions of the graph tokens (rmw_zenoh format; none for the bridge's) the
        base and the agent may declare: a node of the robot's namespace, and the base's
        ``cmd_vel`` subscription and odometry publisher (the agent's: its ``cmd_vel``
        publisher and odometry subscription). The session id, node and entity ids, enclave,
        node name and QoS chunks are ``*``: a real robot chooses them.
    """

    cmd_vel: str
    odom: str
    base_tokens: tuple[str, ...] = ()
    agent_tokens: tuple[str, ...] = ()


def ros2_base(key_format: KeyFormat, domain_id: int, namespace: str, cmd_vel: str = "cmd_vel",
              odom: str = "odom", bridge_prefix: str = "") -> RosBase:
    """The :class:`RosBase` of a base in ``namespace`` (formats of :mod:`transport.ros2`).

    Raises
    ------
    ConfigError
        If a name is not a valid ROS 2 name.
    """
    ns = "/" + namespace.strip("/") if namespace.strip("/") else "/"
    cmd_topic, odom_topic = qualified_topic(ns, cmd_vel), qualified_topic(ns, odom)
    cmd_key = data_key(key_format, domain_id, cmd_topic, TWIST, bridge_prefix)
    odom_key = data_key(key_format, domain_id, odom_topic, ODOM, bridge_prefix)
    if key_format == "bridge":  # the bridge announces DDS entities itself
        return RosBase(cmd_key, odom_key)
    head = f"@ros2_lv/{int(domain_id)}/*/*/*"
    node_ns = mangle(ns if ns != "/" else "")

    def entity(kind: str, topic: str, msgtype: str) -> str:
        return (f"{head}/{kind}/*/{node_ns}/*/{mangle(topic)}/{dds_type_name(msgtype)}/"
                f"{type_hash(msgtype)}/*")

    node = f"{head}/NN/*/{node_ns}/*"
    return RosBase(cmd_key, odom_key,
                   base_tokens=(node, entity("MS", cmd_topic, TWIST),
                                entity("MP", odom_topic, ODOM)),
                   agent_tokens=(node, entity("MP", cmd_topic, TWIST),
                                 entity("MS", odom_topic, ODOM)))


@dataclass(frozen=True)
class Grant:
    """What one identity may do on the fleet's keys (everything else is denied).

    Attributes
    ----------
    identity : str
        Certificate common name.
    put : tuple of str
        Key expressions it may put on.
    subscribe : tuple of str
        Key expressions it may subscribe to (and receive puts on).
    token : tuple of str
        Key expressions it may declare a liveliness token on.
    watch : tuple of str
        Key expressions whose liveliness it may watch (subscribe and query).
    """

    identity: str
    put: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    token: tuple[str, ...] = ()
    watch: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        """Check the identity and make every field a tuple of distinct strings."""
        check_identity(self.identity)
        for name in ("put", "subscribe", "token", "watch"):
            value = getattr(self, name)
            if isinstance(value, str) or not all(isinstance(k, str) and k for k in value):
                raise ConfigError(f"grant {self.identity}: {name}: expected key expressions, "
                                  f"got {value!r}")
            object.__setattr__(self, name, tuple(dict.fromkeys(value)))


def fleet_grants(keys: FleetKeys, robot_states: Mapping[int, Iterable[int]], *,
                 commands: bool, ros2: Mapping[int, RosBase] | None = None) -> list[Grant]:
    """The grants of every identity of a fleet.

    - ``robot<ID>`` puts its own state and its own events (``robot/<ID>/events``), declares
      only its own token, subscribes to the states in ``robot_states[ID]``, the trajectory,
      shape and clock (and its own commands when ``commands``), watches the fleet's
      liveliness; with a ROS 2 base it also puts its ``cmd_vel``, subscribes to its odometry
      and declares its node's graph tokens;
    - ``base<ID>`` (robots in ``ros2`` only) subscribes to its ``cmd_vel``, puts its
      odometry and declares its graph tokens, nothing of the fleet's;
    - ``controller`` (only when ``commands``) puts each robot's commands and its own events
      (``controller/events``), subscribes to every state, the trajectory, shape and clock;
    - ``supervisor`` puts trajectory, shape, clock and its own events (``supervisor/events``),
      subscribes to everything;
    - ``observer`` subscribes to everything and puts nothing, declares no token;
    - ``operator`` is the observer plus putting on ``inject`` (the supervisor checks it).

    The router gets no grant: it relays, it does not publish.

    Parameters
    ----------
    keys : FleetKeys
        The fleet's keys.
    robot_states : mapping of int to iterable of int
        For each robot id, the robot ids whose states it may receive.
    commands : bool
        Whether a centralized controller commands the robots.
    ros2 : mapping of int to RosBase, optional
        The ROS 2 bases, by robot id.

    Returns
    -------
    list of Grant
        Robots in id order, then their bases, controller, supervisor, observer, operator.

    Raises
    ------
    ConfigError
        If a robot id is invalid, a robot may receive a state of a robot not in the fleet, or
        a base is of a robot not in the fleet.
    """
    bases = dict(ros2 or {})
    stray = sorted(set(bases) - set(robot_states))
    if stray:
        raise ConfigError(f"ros2: bases of robots {stray} that are not in the fleet")
    ids = sorted(robot_states)
    fleet_alive = (keys.all_alive, keys.controller_alive, keys.supervisor_alive)
    common = (keys.trajectory, keys.shape, keys.clock)
    grants = []
    for rid in ids:
        sources = sorted(set(robot_states[rid]) - {rid})
        unknown = [s for s in sources if s not in robot_states]
        if unknown:
            raise ConfigError(f"robot {rid}: may receive states of robots {unknown} that are "
                              "not in the fleet")
        base = bases.get(rid)
        grants.append(Grant(
            robot_identity(rid),
            put=(keys.state(rid), keys.robot_events(rid), *((base.cmd_vel,) if base else ())),
            subscribe=(*(keys.state(s) for s in sources), *common,
                       *((keys.cmd(rid),) if commands else ()), *((base.odom,) if base else ())),
            token=(keys.alive(rid), *(base.agent_tokens if base else ())), watch=fleet_alive))
    for rid, base in sorted(bases.items()):
        grants.append(Grant(base_identity(rid), put=(base.odom,), subscribe=(base.cmd_vel,),
                            token=base.base_tokens))
    if commands:
        grants.append(Grant("controller",
                            put=(*(keys.cmd(r) for r in ids), keys.controller_events),
                            subscribe=(keys.all_states, *common),
                            token=(keys.controller_alive,), watch=fleet_alive))
    grants.append(Grant("supervisor", put=(keys.trajectory, keys.shape, keys.clock,
                                           keys.supervisor_events),
                        subscribe=(keys.everything,), token=(keys.supervisor_alive,),
                        watch=(keys.everything,)))
    grants.append(Grant("observer", subscribe=(keys.everything,), watch=(keys.everything,)))
    grants.append(Grant("operator", put=(keys.inject,), subscribe=(keys.everything,),
                        watch=(keys.everything,)))
    return grants


def _rule(rid: str, messages: Sequence[str], flows: Sequence[str],
          key_exprs: Sequence[str]) -> dict[str, Any]:
    return {"id": rid, "permission": "allow", "messages": list(messages), "flows": list(flows),
            "key_exprs": list(key_exprs)}


def access_control(grants: Sequence[Grant], keys: FleetKeys) -> dict[str, Any]:
    """Zenoh's ``access_control`` object for ``grants``, default deny.

    Each grant becomes one subject (``cert_common_names: [identity]``) and up to six allow
    rules, one per (messages, flow) pair, so that no right leaks into another:

    ``<id>/put``
        ``put`` ingress on ``put`` (the identity publishes);
    ``<id>/put-matching``
        ``declare_subscriber`` egress on the whole fleet, ``clusterspace/<fleet>/**``, for
        identities that put on it (and on each put key outside it, a ROS 2 key): Zenoh's
        writer-side filtering drops a client's puts when it has heard of no matching
        subscriber, and a wildcard subscriber (the supervisor's ``**``)
        is only announced through a rule that includes its key expression. Measured with
        zenoh 1.10.2: with this rule on the put keys only, robot 3 of ``chain:3``, which only
        the supervisor subscribes to, published nothing. It reveals which key expressions are
        subscribed to, nothing else;
    ``<id>/subscribe``
        ``declare_subscriber`` ingress on ``subscribe``;
    ``<id>/receive``
        ``put`` egress on ``subscribe`` (the router delivers to it);
    ``<id>/token``
        ``liveliness_token`` ingress on ``token``;
    ``<id>/watch``
        ``declare_liveliness_subscriber`` and ``liveliness_query`` ingress, and
        ``liveliness_token`` egress, on ``watch``.

    Parameters
    ----------
    grants : sequence of Grant
        What each identity may do; identities must be distinct.
    keys : FleetKeys
        The fleet's keys (for the ``put-matching`` rules).
    Returns
    -------
    dict
        ``{"enabled": True, "default_permission": "deny", "rules": [...], "subjects": [...],
        "policies": [...]}``.

    Raises
    ------
    ConfigError
        If two grants have the same identity.
    """
    seen: set[str] = set()
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for g in grants:
        if g.identity in seen:
            raise ConfigError(f"access_control: identity {g.identity!r} granted twice")
        seen.add(g.identity)
        own: list[dict[str, Any]] = []
        if g.put:
            own.append(_rule(f"{g.identity}/put", ["put"], ["ingress"], g.put))
            inside = any(k.startswith(keys.prefix + "/") for k in g.put)
            outside = [k for k in g.put if not k.startswith(keys.prefix + "/")]
            own.append(_rule(f"{g.identity}/put-matching", ["declare_subscriber"], ["egress"],
                             [*([keys.everything] if inside else []), *outside]))
        if g.subscribe:
            own.append(_rule(f"{g.identity}/subscribe", ["declare_subscriber"], ["ingress"],
                             g.subscribe))
            own.append(_rule(f"{g.identity}/receive", ["put"], ["egress"], g.subscribe))
        if g.token:
            own.append(_rule(f"{g.identity}/token", ["liveliness_token"], ["ingress"], g.token))
        if g.watch:
            own.append(_rule(f"{g.identity}/watch",
                             ["declare_liveliness_subscriber", "liveliness_query"], ["ingress"],
                             g.watch))
            own.append(_rule(f"{g.identity}/watch-tokens", ["liveliness_token"], ["egress"],
                             g.watch))
        if not own:
            continue
        rules += own
        subjects.append({"id": g.identity, "cert_common_names": [g.identity]})
        policies.append({"id": g.identity, "rules": [r["id"] for r in own],
                         "subjects": [g.identity]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def rules_problem(path: Path | None) -> str:
    """Why the router configuration ``path`` does not enforce access rules, or ``""``.

    The file is loaded as Zenoh loads it (JSON5: comments, trailing commas, unquoted keys),
    and its ``access_control`` must be enabled, deny by default and hold at least one policy.

    Parameters
    ----------
    path : pathlib.Path or None
        The ``--config`` file (None: there is none).

    Returns
    -------
    str
        ``""`` when it enforces rules, else what is wrong, naming the file.
    """
    if path is None:
        return "no --config file"
    try:
        acl = json.loads(zenoh.Config.from_file(str(path)).get_json("access_control"))
    except Exception as exc:
        return f"{path} does not load as a Zenoh configuration ({exc})"
    if not isinstance(acl, dict) or acl.get("enabled") is not True:
        return f"{path}: access_control is not enabled"
    if acl.get("default_permission") != "deny":
        return (f"{path}: access_control.default_permission is "
                f"{acl.get('default_permission')!r}, not \"deny\"")
    if not acl.get("policies"):
        return f"{path}: access_control has no policies"
    return ""
