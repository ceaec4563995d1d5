"""ROS 2 wire format and the ros2 base's logic, without processes: CDR payloads byte-exact
against fixtures serialized once with rosbags (tests/data/ros2_fixtures.json), RIHS01 hashes
against rosbags and the published values, rmw_zenoh's keys, graph tokens and attachment layout
against samples of a real rmw_zenoh graph, the frame conversions (property tests), the
``[bases]`` scenario table, and :class:`agents.bases.ros2.Ros2Base` braking on stale odometry."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.bases.ros2 import Ros2Base, body_twist, odom_to_world
from agents.scenario.bases import BaseSpec
from agents.scenario.catalog import parse_scenario_text
from agents.scenario.errors import ScenarioError
from transport import ros2
from transport.exceptions import MessageError
from transport.ros2 import (
    ODOM,
    TWIST,
    Odometry,
    Twist,
    data_key,
    decode_attachment,
    decode_odometry,
    decode_twist,
    encode_attachment,
    encode_odometry,
    encode_twist,
    liveliness_key,
    node_liveliness_key,
    qualified_topic,
    type_hash,
)

FIXTURES = json.loads((Path(__file__).parent / "data" / "ros2_fixtures.json").read_text())

#: The hashes as published for ROS 2 Jazzy (issue 13), written out here on purpose.
TWIST_RIHS = "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
ODOM_RIHS = "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"

finite = st.floats(-50.0, 50.0, allow_nan=False)


# ------------------------------------------------------------------------------- payloads
def test_twist_payload_is_byte_exact_against_the_rosbags_fixture():
    f = FIXTURES["twist"]
    want = bytes.fromhex(f["cdr_hex"])
    got = encode_twist(Twist(**f["fields"]))
    assert got == want
    assert got[:4] == b"\x00\x01\x00\x00"  # CDR little endian encapsulation header
    assert len(got) == 4 + 6 * 8
    assert decode_twist(want) == Twist(**f["fields"])


def test_odometry_payload_is_byte_exact_against_the_rosbags_fixture():
    f = FIXTURES["odometry"]
    v = f["fields"]
    want = bytes.fromhex(f["cdr_hex"])
    o = Odometry(stamp=v["stamp_sec"] + v["stamp_nanosec"] * 1e-9, frame_id=v["frame_id"],
                 child_frame_id=v["child_frame_id"], x=v["x"], y=v["y"], yaw=v["yaw"],
                 vx=v["vx"], vy=v["vy"], wz=v["wz"])
    got = encode_odometry(o)
    assert got == want
    assert got[:4] == b"\x00\x01\x00\x00"
    back = decode_odometry(want)
    assert back.frame_id == "odom" and back.child_frame_id == "base_link"
    assert back.yaw == pytest.approx(v["yaw"], abs=1e-12)
    assert (back.x, back.y, back.vx, back.vy, back.wz) == (v["x"], v["y"], v["vx"], v["vy"],
                                                          v["wz"])
    assert back.stamp == pytest.approx(o.stamp, abs=1e-6)


@settings(max_examples=200, deadline=None)
@given(finite, finite, finite)
def test_twist_round_trips(vx, vy, wz):
    assert decode_twist(encode_twist(Twist(vx, vy, wz))) == Twist(vx, vy, wz)


@settings(max_examples=200, deadline=None)
@given(finite, finite, st.floats(-3.14, 3.14), finite, finite, finite,
       st.floats(0.0, 2e9))
def test_odometry_round_trips(x, y, yaw, vx, vy, wz, stamp):
    o = decode_odometry(encode_odometry(Odometry(stamp, "odom", "base_link", x, y, yaw,
                                                 vx, vy, wz)))
    assert (o.x, o.y, o.vx, o.vy, o.wz) == (x, y, vx, vy, wz)
    assert math.isclose(o.yaw, yaw, abs_tol=1e-9)
    assert abs(o.stamp - stamp) < 2e-6


@pytest.mark.parametrize("bad", [b"", b"\x00\x01\x00\x00", b"\x00\x01\x00\x00" + b"\x01" * 20])
def test_malformed_payloads_are_refused(bad):
    with pytest.raises(MessageError):
        decode_twist(bad)
    with pytest.raises(MessageError):
        decode_odometry(bad)


def test_a_non_finite_twist_is_refused():
    nan = encode_twist(Twist(float("nan"), 0.0, 0.0))
    with pytest.raises(MessageError, match="non-finite"):
        decode_twist(nan)


# ------------------------------------------------------------------------- hashes and keys
def test_type_hashes_match_rosbags_and_the_published_values():
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    assert type_hash(TWIST) == store.hash_rihs01(TWIST) == ros2.TWIST_HASH == TWIST_RIHS
    assert type_hash(ODOM) == store.hash_rihs01(ODOM) == ros2.ODOM_HASH == ODOM_RIHS


def test_rmw_zenoh_data_keys():
    topic = qualified_topic("robot1", "cmd_vel")
    assert topic == "/robot1/cmd_vel"
    assert data_key("rmw_zenoh", 0, topic, TWIST) == (
        "0/robot1/cmd_vel/geometry_msgs::msg::dds_::Twist_/" + TWIST_RIHS)
    assert data_key("rmw_zenoh", 7, qualified_topic("/robot1/", "odom"), ODOM) == (
        "7/robot1/odom/nav_msgs::msg::dds_::Odometry_/" + ODOM_RIHS)
    # an absolute topic ignores the namespace; a key of a real rmw_zenoh graph (domain 87)
    assert data_key("rmw_zenoh", 87, qualified_topic("robot1", "/chatter"),
                    "std_msgs/msg/String") == (
        "87/chatter/std_msgs::msg::dds_::String_/"
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18")


def test_bridge_keys_have_no_type_and_an_optional_prefix():
    topic = qualified_topic("robot1", "cmd_vel")
    assert data_key("bridge", 0, topic, TWIST) == "robot1/cmd_vel"
    assert data_key("bridge", 0, topic, TWIST, bridge_prefix="/fleetA/") == "fleetA/robot1/cmd_vel"


def test_graph_tokens_match_a_real_rmw_zenoh_graph():
    # tokens of the ROS 2 talker/listener demo on rmw_zenoh (domain 87), as its graph shows them
    listener = ("@ros2_lv/87/f54a4cdf922715d7d8be8d57bc314b9b/0/11/MS/%/%/listener/%chatter/"
                "std_msgs::msg::dds_::String_/"
                "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/"
                "::,10:,:,:,,")
    assert liveliness_key(87, "f54a4cdf922715d7d8be8d57bc314b9b", 0, 11, "MS", "/", "listener",
                          "/chatter", "std_msgs/msg/String") == listener
    assert node_liveliness_key(87, "78cf7f7f723020cd89f943acf3eb2710", 0, "/", "talker") == (
        "@ros2_lv/87/78cf7f7f723020cd89f943acf3eb2710/0/0/NN/%/%/talker")


def test_graph_tokens_of_a_namespaced_robot():
    key = liveliness_key(0, "abc", 0, 1, "MP", "/robot1", "clusterspace_agent1",
                         "/robot1/cmd_vel", TWIST)
    assert key == ("@ros2_lv/0/abc/0/1/MP/%/%robot1/clusterspace_agent1/%robot1%cmd_vel/"
                   "geometry_msgs::msg::dds_::Twist_/" + TWIST_RIHS + "/::,10:,:,:,,")


@pytest.mark.parametrize("ns,topic", [("robot1", "cmd vel"), ("1robot", "cmd_vel"),
                                      ("robot1", ""), ("a//b", "odom")])
def test_bad_ros_names_are_refused(ns, topic):
    with pytest.raises(ValueError, match="ROS 2 name"):
        qualified_topic(ns, topic)


# ------------------------------------------------------------------------------ attachment
def test_attachment_layout():
    gid = bytes(range(16))
    att = encode_attachment(3, 1_765_000_000_123_456_789, gid)
    assert len(att) == 33
    assert att[:8] == (3).to_bytes(8, "little")
    assert att[8:16] == (1_765_000_000_123_456_789).to_bytes(8, "little")
    assert att[16] == 16 and att[17:] == gid
    a = decode_attachment(att)
    assert (a.seq, a.stamp_ns, a.gid) == (3, 1_765_000_000_123_456_789, gid)


def test_an_attachment_of_a_real_rmw_zenoh_sample_decodes():
    a = decode_attachment(bytes.fromhex(
        "0300000000000000dca5f02d39ace8181031b1bb10e2fda68e3b7018e216540748"))
    assert a.seq == 3 and a.gid == bytes.fromhex("31b1bb10e2fda68e3b7018e216540748")
    assert 1.7e18 < a.stamp_ns < 1.9e18  # ns since the epoch, in 2024-2030


@pytest.mark.parametrize("bad", [None, b"", b"\x00" * 32, b"\x00" * 16 + b"\x0f" + b"\x00" * 16])
def test_bad_attachments_are_refused(bad):
    with pytest.raises(MessageError, match="attachment"):
        decode_attachment(bad)


# ------------------------------------------------------------------------------ frames
@settings(max_examples=300, deadline=None)
@given(st.tuples(finite, finite, st.floats(-3.1, 3.1)), st.floats(0.05, 0.5), finite, finite,
       st.floats(-3.1, 3.1), st.floats(-2, 2), st.floats(-2, 2))
def test_odometry_maps_to_the_world_look_ahead_point(origin, L, x, y, yaw, v, w):
    pose, vel = odom_to_world(origin, L, x, y, yaw, v, 0.0, w)
    # the look-ahead point moves as the body's v, w say: differentiate numerically
    h = 1e-6
    th = origin[2] + yaw
    p2, _ = odom_to_world(origin, L, x + v * math.cos(yaw) * h, y + v * math.sin(yaw) * h,
                          yaw + w * h, v, 0.0, w)
    assert math.isclose((p2[0] - pose[0]) / h, vel[0], abs_tol=1e-4)
    assert math.isclose((p2[1] - pose[1]) / h, vel[1], abs_tol=1e-4)
    assert math.isclose(math.cos(pose[2]), math.cos(th), abs_tol=1e-9)
    # the odometry origin is the world origin pose of base_link
    p0, _ = odom_to_world(origin, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert p0[:2] == pytest.approx(origin[:2], abs=1e-9)


@settings(max_examples=300, deadline=None)
@given(finite, finite, finite, st.floats(-3.2, 3.2), st.floats(0.05, 0.5))
def test_body_twist_inverts_the_frame_change(ux, uy, uw, th, L):
    big = 1e6
    h = body_twist((ux, uy, uw), th, True, 0.0, big, big)
    c, s = math.cos(th), math.sin(th)
    assert math.isclose(c * h.vx - s * h.vy, ux, abs_tol=1e-9)
    assert math.isclose(s * h.vx + c * h.vy, uy, abs_tol=1e-9) and h.wz == uw
    d = body_twist((ux, uy, uw), th, False, L, big, big)
    assert d.vy == 0.0  # a diff-drive robot: v and w give the look-ahead point's (ux, uy)
    assert math.isclose(d.vx * c - L * d.wz * s, ux, abs_tol=1e-7)
    assert math.isclose(d.vx * s + L * d.wz * c, uy, abs_tol=1e-7)


@settings(max_examples=300, deadline=None)
@given(finite, finite, finite, st.floats(-3.2, 3.2), st.floats(0.1, 2.0), st.floats(0.1, 4.0))
def test_body_twist_is_scaled_as_a_whole(ux, uy, uw, th, vmax, wmax):
    free = body_twist((ux, uy, uw), th, False, 0.2, 1e9, 1e9)
    t = body_twist((ux, uy, uw), th, False, 0.2, vmax, wmax)
    assert abs(t.vx) <= vmax * (1 + 1e-12) and abs(t.wz) <= wmax * (1 + 1e-12)
    # the same curvature (where both twists are normal floats: a subnormal loses its digits)
    if min(abs(free.vx), abs(free.wz), abs(t.vx), abs(t.wz)) > 1e-300:
        assert math.isclose(t.wz / t.vx, free.wz / free.vx, rel_tol=1e-9)


# ---------------------------------------------------------------------------- scenario
_SC = """
name = "s"
[definition]
type = "lead_follower"
parents = {{ "2" = 1 }}
[robots]
ids = [1, 2]
model = "diffdrive"
[shape]
d2 = 1.0
psi2 = 1.5
{bases}
"""


def _scenario(bases: str):
    return parse_scenario_text(_SC.format(bases=bases), "test.toml")


def test_bases_default_and_per_robot_entries():
    sc = _scenario('[bases.default]\nbase = "ros2"\nnamespace = "robot{id}"\n'
                   '[bases.2]\nnamespace = "tb3"\ndomain_id = 4\nkey_format = "bridge"\n')
    assert [b.namespace for b in sc.bases] == ["robot1", "tb3"]
    assert sc.bases[1].domain_id == 4 and sc.bases[1].key_format == "bridge"
    assert sc.bases[0].v_max == sc.limits.v_max and all(b.is_ros2 for b in sc.bases)
    plain = _scenario("")
    assert plain.base_of(0).base == "sim-diffdrive" and not plain.base_of(1).is_ros2


@pytest.mark.parametrize("bases,key", [
    ('[bases.default]\nbase = "ros3"', "bases.default.base"),
    ('[bases.2]\nbase = "sim-holonomic"', "bases.2.base"),
    ('[bases.2]\nbase = "ros2"\nnamespace = "r"\ndomain_id = 300', "bases.2.domain_id"),
    ('[bases.2]\nbase = "ros2"\nnamespace = "r"\ncolour = 1', "[bases.2]"),
    ('[bases.3]\nbase = "ros2"', "[bases]"),
    ('[bases.2]\nbase = "ros2"', "bases.2.namespace"),
    ('[bases.2]\nbase = "ros2"\nnamespace = "9r"', "bases.2.namespace"),
    ('[bases.2]\nbase = "ros2"\nnamespace = "r"\nkey_format = "dds"', "bases.2.key_format"),
    ('[bases.2]\nbase = "ros2"\nnamespace = "r"\nodom_timeout = 0', "bases.2.odom_timeout"),
    ('[bases.2]\nbase = "ros2"\nnamespace = "r"\nstandin = 1', "bases.2.standin"),
])
def test_bad_bases_name_the_file_and_key(bases, key):
    with pytest.raises(ScenarioError) as err:
        _scenario(bases)
    assert "test.toml" in str(err.value) and key in str(err.value)


# ------------------------------------------------------------- the base's logic, in memory
class _Wire:
    """Captures what a Ros2Base publishes (an in-memory stand-in for its RosLink)."""

    def __init__(self) -> None:
        self.sent: list[Twist] = []

    def publish(self, key: str, payload: bytes) -> None:
        self.sent.append(decode_twist(payload))


def _base() -> tuple[Ros2Base, _Wire, list[str]]:
    spec = BaseSpec(base="ros2", namespace="robot1", odom_timeout=0.25, v_max=1.0, w_max=2.0)
    b = Ros2Base(spec, "diffdrive", (1.0, 2.0, 0.0), 0.2, 1)
    wire, events = _Wire(), []
    b.link = wire  # type: ignore[assignment]
    b._event = lambda what, detail: events.append(what)
    b.cmd_key = "k"
    return b, wire, events


def _odom(b: Ros2Base, t: float, x: float = 0.0, v: float = 0.3) -> None:
    b._on_odom("odom", encode_odometry(Odometry(t, "odom", "base_link", x, 0.0, 0.0, v, 0.0,
                                                0.0)),
               encode_attachment(1, int(t * 1e9), bytes(16)), t)


def test_the_base_holds_still_until_odometry_then_drives_then_brakes_when_it_goes_stale():
    b, wire, events = _base()
    b._attached = 100.0
    b._send(100.0)
    assert wire.sent[-1] == Twist(0.0, 0.0, 0.0)  # no odometry yet: at rest
    r = b.read(100.0)
    assert r.pose == (1.0, 2.0, 0.0) and r.fresh
    _odom(b, 100.0, x=0.5)
    r = b.read(100.1)  # odom origin is the axle, 0.2 m behind the look-ahead point
    assert r.fresh and r.pose[0] == pytest.approx(1.0 + 0.5 + 0.3 * 0.1)
    b.u = (0.4, 0.0, 0.0)
    b._send(100.1)
    assert wire.sent[-1].vx == pytest.approx(0.4)
    b._send(100.5)  # 0.5 s without odometry: stale, brake
    assert wire.sent[-1] == Twist(0.0, 0.0, 0.0) and events == ["odom_stale"]
    assert not b.read(100.5).fresh and b.stats()["odom_stale"] == 1
    _odom(b, 100.6, x=0.7)
    assert b.read(100.6).fresh and events == ["odom_stale", "odom_fresh"]
    assert b.stats()["odom_late"] == 1  # a 0.6 s gap
    b.stop()
    assert wire.sent[-1] == Twist(0.0, 0.0, 0.0)


def test_the_base_drops_odometry_without_a_valid_attachment():
    b, _, _ = _base()
    good = encode_odometry(Odometry(1.0, "odom", "base_link", 0, 0, 0, 0, 0, 0))
    b._on_odom("odom", good, None, 1.0)
    b._on_odom("odom", good[:20], encode_attachment(1, 1, bytes(16)), 1.0)
    assert b.odom_rejected == 2 and b.odom_received == 0


# ------------------------------------------------------------- the stand-in's logic, in memory
def _standin(model):
    from agents.bases.standin import StandIn, StandInRobot
    from cluster.control import VelocityLimits
    from transport.config import SessionSettings

    lim = VelocityLimits(v_max=1.0, w_max=2.0, a_max=100.0, alpha_max=100.0, tau=0.0)
    return StandInRobot(StandIn(namespace="robot1", model=model, limits=lim), SessionSettings())


@pytest.mark.parametrize("model", ["diffdrive", "holonomic"])
def test_the_stand_in_integrates_its_twist_in_the_body_frame(model):
    r = _standin(model)
    tw = encode_twist(Twist(0.5, 0.25, 0.0))
    r._on_twist("k", tw, encode_attachment(1, 0, bytes(16)), 0.0)
    r.plant.reset(r.plant.pose)  # (at rest, heading 0)
    t0 = r.last_twist
    assert t0 is not None
    r.integrate(0.4, t0 + 0.4)
    o = r.odometry(0.0)
    side = 0.25 if model == "holonomic" else 0.0  # a diff-drive robot has no linear.y
    assert o.x == pytest.approx(0.2, abs=1e-3) and o.y == pytest.approx(side * 0.4, abs=1e-3)
    assert o.vx == pytest.approx(0.5) and o.vy == pytest.approx(side)
    # no Twist for longer than the watchdog: it brakes to rest
    r.integrate(0.2, t0 + 0.6)
    assert r.trips == 1 and r.tripped and abs(r.odometry(0.0).vx) < 1e-9


def test_the_stand_in_drops_twists_without_a_valid_attachment():
    r = _standin("diffdrive")
    r._on_twist("k", encode_twist(Twist(0.5, 0.0, 0.0)), None, 0.0)
    r._on_twist("k", b"\x00\x01\x00\x00", encode_attachment(1, 0, bytes(16)), 0.0)
    assert r.rejected == 2 and r.received == 0 and r.twist == (0.0, 0.0, 0.0)
