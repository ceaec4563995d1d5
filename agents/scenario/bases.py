"""A scenario's ``[bases]`` table: which robot base each agent drives, and how to reach it.

::

    [bases.default]          # every robot without a table of its own
    base = "ros2"            # "sim-holonomic" | "sim-diffdrive" | "ros2"
    namespace = "robot{id}"  # {id}: the robot id
    standin = true           # clusterspace run starts a stand-in ROS 2 robot for it

    [bases.2]                # robot 2 only (keys not given come from bases.default)
    namespace = "tb3_2"

A simulated base must match ``robots.model`` (the reference simulator and the control laws
follow it); a ``ros2`` base moves as ``robots.model`` says too (diff-drive: Twist ``linear.x``
and ``angular.z``; holonomic: also ``linear.y``). Errors name the file and the key
(``bases.2.domain_id``). See docs/scenarios.md.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any, Final, Literal, get_args

from agents.scenario.errors import ScenarioError, field_error
from cluster.control import VelocityLimits
from cluster.options import RobotModel, check_option

__all__ = ["BASE_KINDS", "BaseKind", "BaseSpec", "parse_bases", "sim_base"]

#: What an agent drives: its own simulated plant, or a ROS 2 robot over Zenoh.
BaseKind = Literal["sim-holonomic", "sim-diffdrive", "ros2"]
#: Allowed values of :data:`BaseKind`.
BASE_KINDS: Final[tuple[BaseKind, ...]] = get_args(BaseKind)
#: How a ``ros2`` base's topics are keyed (transport.ros2.KeyFormat; repeated here because
#: agents/ does not reach into the wire format to validate a scenario).
_KEY_FORMATS: Final = ("rmw_zenoh", "bridge")
_KEYS: Final = {"base", "domain_id", "namespace", "cmd_vel", "odom", "key_format",
                "bridge_prefix", "v_max", "w_max", "odom_timeout", "command_rate", "standin",
                "standin_noise"}


@dataclass(frozen=True)
class BaseSpec:
    """One robot's base.

    Attributes
    ----------
    base : {"sim-holonomic", "sim-diffdrive", "ros2"}
    domain_id : int
        ROS_DOMAIN_ID (0..232).
    namespace : str
        The robot's ROS namespace, ``{id}`` already replaced (``"robot2"``; "" for none).
    cmd_vel, odom : str
        Topic names, relative to the namespace (or absolute with a leading ``/``).
    key_format : {"rmw_zenoh", "bridge"}
        rmw_zenoh's keys and graph tokens, or zenoh-bridge-ros2dds's keys.
    bridge_prefix : str
        zenoh-bridge-ros2dds's ``namespace`` setting ("" for none).
    v_max, w_max : float
        The robot's own speed (m/s) and turn-rate (rad/s) limits: a Twist is scaled to them
        as a whole (default: ``[limits]``).
    odom_timeout : float
        Odometry older than this (s) brakes the robot (zero Twist) and takes it out of the
        formation until it is back.
    command_rate : float
        Lowest rate (Hz) at which a Twist is sent, whatever the control mode, so a base's
        ``cmd_vel`` watchdog never fires while the agent runs.
    standin : bool
        ``clusterspace run`` / ``start_fleet.sh`` start a stand-in ROS 2 robot
        (``clusterspace ros2-sim-robot``) for this robot.
    standin_noise : float
        Standard deviation (m, and rad / 10) of the stand-in's odometry noise.
    """

    base: BaseKind = "sim-holonomic"
    domain_id: int = 0
    namespace: str = ""
    cmd_vel: str = "cmd_vel"
    odom: str = "odom"
    key_format: Literal["rmw_zenoh", "bridge"] = "rmw_zenoh"
    bridge_prefix: str = ""
    v_max: float = 1.0
    w_max: float = 2.0
    odom_timeout: float = 0.25
    command_rate: float = 10.0
    standin: bool = False
    standin_noise: float = 0.0

    @property
    def is_ros2(self) -> bool:
        """Whether this is a ROS 2 robot."""
        return self.base == "ros2"


def sim_base(model: RobotModel, limits: VelocityLimits) -> BaseSpec:
    """The simulated base of ``model`` (every robot's, without a ``[bases]`` table)."""
    kind: BaseKind = "sim-holonomic" if model == "holonomic" else "sim-diffdrive"
    return BaseSpec(base=kind, v_max=limits.v_max, w_max=limits.w_max)


def _name(v: Any, source: str, key: str, rid: int) -> str:
    if not isinstance(v, str):
        raise field_error(source, key, f"expected a string, got {v!r}")
    s = v.replace("{id}", str(rid))
    body = s.strip("/")
    ok = all(ch.isalnum() or ch in "_/" for ch in s) and "//" not in s and \
        not (body and body[0].isdigit())
    if not ok:
        raise field_error(source, key, f"not a valid ROS 2 name (letters, digits, '_' and '/', not "
                   f"starting with a digit): {v!r}")
    return s


def _entry(table: Mapping[str, Any], source: str, where: str, rid: int, into: BaseSpec,
           model: RobotModel) -> BaseSpec:
    unknown = sorted(set(table) - _KEYS)
    if unknown:
        raise field_error(source, f"[{where}]", f"unknown key(s) {unknown}; expected some of "
                   f"{sorted(_KEYS)}")
    out: dict[str, Any] = {}
    for k, v in table.items():
        key = f"{where}.{k}"
        if k == "base":
            out[k] = check_option(f"{source}: {key}", v, BASE_KINDS, ScenarioError)
        elif k == "key_format":
            out[k] = check_option(f"{source}: {key}", v, _KEY_FORMATS, ScenarioError)
        elif k == "domain_id":
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 232:
                raise field_error(source, key, f"expected an integer 0..232, got {v!r}")
            out[k] = v
        elif k in ("namespace", "cmd_vel", "odom", "bridge_prefix"):
            out[k] = _name(v, source, key, rid)
            if k in ("cmd_vel", "odom") and not out[k].strip("/"):
                raise field_error(source, key, "expected a topic name, got an empty one")
        elif k == "standin":
            if not isinstance(v, bool):
                raise field_error(source, key, f"expected true or false, got {v!r}")
            out[k] = v
        else:  # numbers
            ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            if not ok or v < 0 or (v == 0 and k != "standin_noise"):
                what = ">= 0" if k == "standin_noise" else "> 0"
                raise field_error(source, key, f"expected a number {what}, got {v!r}")
            out[k] = float(v)
    spec = replace(into, **out)
    if spec.base != "ros2" and spec.base != f"sim-{model}":
        raise field_error(source, f"{where}.base", f"{spec.base!r} does not match robots.model "
                   f"{model!r}; use 'sim-{model}' or 'ros2'")
    return spec


def parse_bases(raw: Any, ids: list[int], model: RobotModel, limits: VelocityLimits,
                source: str) -> tuple[BaseSpec, ...]:
    """The base of every robot (in ``ids`` order) from a scenario's ``[bases]`` table.

    Parameters
    ----------
    raw : dict or None
        The ``[bases]`` table as read (None: every robot is simulated, as ``robots.model``).
    ids : list of int
    model : {"holonomic", "diffdrive"}
    limits : VelocityLimits
        ``[limits]``: the default ``v_max`` and ``w_max``.
    source : str
        The scenario's file, named in errors.

    Raises
    ------
    ScenarioError
        Naming the file and the key.
    """
    default = sim_base(model, limits)
    if raw is None:
        return tuple(default for _ in ids)
    if not isinstance(raw, dict):
        raise field_error(source, "bases", f"expected a table, got {type(raw).__name__}")
    allowed = {"default", *(str(i) for i in ids)}
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise field_error(source, "[bases]",
                          f"unknown key(s) {unknown}; expected 'default' or robot "
                   f"ids {ids}")
    for k, v in raw.items():
        if not isinstance(v, dict):
            raise field_error(source, f"bases.{k}", f"expected a table, got {type(v).__name__}")
    out = []
    for rid in ids:
        spec = _entry(raw.get("default", {}), source, "bases.default", rid, default, model)
        if str(rid) in raw:
            spec = _entry(raw[str(rid)], source, f"bases.{rid}", rid, spec, model)
        if spec.is_ros2:
            if not spec.namespace.strip("/") and not (spec.cmd_vel.startswith("/")
                                                      and spec.odom.startswith("/")):
                where = f"bases.{rid}" if str(rid) in raw else "bases.default"
                raise field_error(source, f"{where}.namespace", "a ros2 base needs a namespace (or "
                           "absolute cmd_vel and odom topics)")
            if spec.odom_timeout * spec.command_rate < 1.0:
                raise field_error(source, f"bases.{rid}.odom_timeout",
                           f"{spec.odom_timeout:g} s is shorter than one command period "
                           f"(command_rate {spec.command_rate:g} Hz)")
        else:  # a simulated robot has no stand-in, whatever bases.default says
            spec = replace(spec, standin=False)
        out.append(spec)
    return tuple(out)
