"""ROS bags (issue 22): bags written here with rosbags itself (ROS 1, ROS 2 sqlite3 and
mcap) for every supported message type; a known trajectory in a bag gives the same
statistics as the same trajectory in CSV (1e-12), as a source and as a reference."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

import rtls_eval
from rtls_eval.exceptions import InputError
from rtls_eval.io.rosbag import read_rosbag

ROS1 = get_typestore(Stores.ROS1_NOETIC)
ROS2 = get_typestore(Stores.ROS2_HUMBLE)
T0 = 1_700_000_000


def track(n=300, seed=0):
    """Stamps (sec, nanosec) at 20 Hz and positions on a circle with 2 cm noise."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    sec = T0 + k // 20
    nsec = (k % 20) * 50_000_000 + 123
    ang = k / n * 2 * np.pi
    xyz = np.column_stack([4 + 3 * np.cos(ang), 5 + 3 * np.sin(ang), np.full(n, 1.1)])
    return sec, nsec, xyz + rng.normal(0, 0.02, xyz.shape)


def make(store, name, **kw):
    cls = store.types[name]
    names = {f.name for f in dataclasses.fields(cls)}
    if "seq" in names and "seq" not in kw:
        kw["seq"] = 0
    return cls(**{k: v for k, v in kw.items() if k in names})


def header(store, sec, nsec, frame="map"):
    stamp = make(store, "builtin_interfaces/msg/Time", sec=int(sec), nanosec=int(nsec))
    return make(store, "std_msgs/msg/Header", stamp=stamp, frame_id=frame)


def point(store, p):
    return make(store, "geometry_msgs/msg/Point", x=float(p[0]), y=float(p[1]), z=float(p[2]))


def pose(store, p):
    q = make(store, "geometry_msgs/msg/Quaternion", x=0.0, y=0.0, z=0.0, w=1.0)
    return make(store, "geometry_msgs/msg/Pose", position=point(store, p), orientation=q)


def message(store, msgtype, sec, nsec, p, frame="map"):
    h = header(store, sec, nsec, frame)
    if msgtype == "geometry_msgs/msg/PoseStamped":
        return make(store, msgtype, header=h, pose=pose(store, p))
    if msgtype == "geometry_msgs/msg/PointStamped":
        return make(store, msgtype, header=h, point=point(store, p))
    cov = make(store, "geometry_msgs/msg/PoseWithCovariance", pose=pose(store, p),
               covariance=np.zeros(36))
    if msgtype == "geometry_msgs/msg/PoseWithCovarianceStamped":
        return make(store, msgtype, header=h, pose=cov)
    if msgtype == "nav_msgs/msg/Odometry":
        z = make(store, "geometry_msgs/msg/Vector3", x=0.0, y=0.0, z=0.0)
        tw = make(store, "geometry_msgs/msg/TwistWithCovariance",
                  twist=make(store, "geometry_msgs/msg/Twist", linear=z, angular=z),
                  covariance=np.zeros(36))
        return make(store, msgtype, header=h, child_frame_id="base_link", pose=cov, twist=tw)
    raise AssertionError(msgtype)


def tf_message(store, sec, nsec, bodies):
    trs = []
    for child, p in bodies.items():
        v = make(store, "geometry_msgs/msg/Vector3", x=float(p[0]), y=float(p[1]),
                 z=float(p[2]))
        q = make(store, "geometry_msgs/msg/Quaternion", x=0.0, y=0.0, z=0.0, w=1.0)
        trs.append(make(store, "geometry_msgs/msg/TransformStamped",
                        header=header(store, sec, nsec, "world"), child_frame_id=child,
                        transform=make(store, "geometry_msgs/msg/Transform", translation=v,
                                       rotation=q)))
    return make(store, "tf2_msgs/msg/TFMessage", transforms=trs)


def write_bag(path, kind, topic, msgtype, msgs, rx_delay_ns=7_000_000):
    """Write (sec, nsec, message) to a bag: kind "ros1", "sqlite3" or "mcap"."""
    if kind == "ros1":
        with Writer1(path) as w:
            conn = w.add_connection(topic, msgtype, typestore=ROS1)
            for sec, nsec, m in msgs:
                w.write(conn, int(sec) * 10**9 + int(nsec) + rx_delay_ns,
                        ROS1.serialize_ros1(m, msgtype))
        return path
    plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
    with Writer2(path, version=9, storage_plugin=plugin) as w:
        conn = w.add_connection(topic, msgtype, typestore=ROS2)
        for sec, nsec, m in msgs:
            w.write(conn, int(sec) * 10**9 + int(nsec) + rx_delay_ns,
                    ROS2.serialize_cdr(m, msgtype))
    return path


CASES = [("ros1", "geometry_msgs/msg/PoseStamped"),
         ("ros1", "geometry_msgs/msg/PoseWithCovarianceStamped"),
         ("sqlite3", "geometry_msgs/msg/PointStamped"),
         ("mcap", "nav_msgs/msg/Odometry"),
         ("sqlite3", "geometry_msgs/msg/PoseStamped")]


@pytest.mark.parametrize(("kind", "msgtype"), CASES)
def test_each_message_type_and_storage_reads_back(tmp_path, kind, msgtype):
    sec, nsec, xyz = track(50)
    store = ROS1 if kind == "ros1" else ROS2
    msgs = [(s, ns, message(store, msgtype, s, ns, p)) for s, ns, p in zip(sec, nsec, xyz,
                                                                          strict=True)]
    path = write_bag(tmp_path / ("b.bag" if kind == "ros1" else "b"), kind, "/mocap/tag0",
                     msgtype, msgs)
    df, meta = read_rosbag(path, topic="/mocap/tag0")
    t = sec.astype(float) + 1e-9 * nsec.astype(float)
    np.testing.assert_array_equal(df["t_s"], t)
    np.testing.assert_array_equal(df[["x_m", "y_m", "z_m"]].to_numpy(), xyz)
    np.testing.assert_allclose(df["t_rx_s"] - df["t_s"], 0.007, atol=1e-6)
    assert meta.details["msgtype"] == msgtype and meta.details["frame_id"] == "map"
    assert (df["id"] == "/mocap/tag0").all() and meta.skipped == {}
    rx, _ = read_rosbag(path, topic="/mocap/tag0", stamp="receive")
    np.testing.assert_allclose(rx["t_s"], t + 0.007, atol=1e-6)


def test_tf_child_frame_and_zero_stamps(tmp_path):
    sec, nsec, xyz = track(40)
    msgs = [(s, ns, tf_message(ROS2, s if k != 5 else 0, ns if k != 5 else 0,
                               {"tag0": p, "robot": p + 1.0}))
            for k, (s, ns, p) in enumerate(zip(sec, nsec, xyz, strict=True))]
    path = write_bag(tmp_path / "tf", "sqlite3", "/tf", "tf2_msgs/msg/TFMessage", msgs)
    df, meta = read_rosbag(path, topic="/tf", child_frame="robot", source_name="robot")
    assert meta.lines_read == 80 and meta.rows == 39
    assert meta.skipped == {"other_frame": 40, "missing_timestamp": 1}
    keep = np.arange(40) != 5
    np.testing.assert_array_equal(df[["x_m", "y_m"]].to_numpy(), xyz[keep, :2] + 1.0)
    with pytest.raises(InputError, match="needs child_frame"):
        read_rosbag(path, topic="/tf")
    with pytest.raises(InputError, match=r"no transform of child frame 'arm'.*robot, tag0"):
        read_rosbag(path, topic="/tf", child_frame="arm")


def test_bad_bags_and_topics(tmp_path):
    sec, nsec, xyz = track(5)
    msgs = [(s, ns, message(ROS2, "geometry_msgs/msg/PoseStamped", s, ns, p))
            for s, ns, p in zip(sec, nsec, xyz, strict=True)]
    path = write_bag(tmp_path / "b", "mcap", "/vicon/tag0/pose",
                     "geometry_msgs/msg/PoseStamped", msgs)
    with pytest.raises(InputError, match=r"no topic '/vicon/tag1/pose'.*"
                                         r"/vicon/tag0/pose \(geometry_msgs/msg/PoseStamped\)"):
        read_rosbag(path, topic="/vicon/tag1/pose")
    s = ROS2.types["std_msgs/msg/String"](data="hi")
    other = write_bag(tmp_path / "s", "sqlite3", "/chat", "std_msgs/msg/String",
                      [(T0, 0, s)])
    with pytest.raises(InputError, match="has type std_msgs/msg/String; supported"):
        read_rosbag(other, topic="/chat")
    (tmp_path / "junk.bag").write_bytes(b"not a bag")
    with pytest.raises(InputError, match="not a readable ROS bag"):
        read_rosbag(tmp_path / "junk.bag", topic="/x")
    with pytest.raises(InputError, match="stamp"):
        read_rosbag(path, topic="/vicon/tag0/pose", stamp="now")
    # one topic with positions in two frames: not comparable
    mixed = [(s, ns, message(ROS2, "geometry_msgs/msg/PoseStamped", s, ns, p,
                             frame="map" if k % 2 else "odom"))
             for k, (s, ns, p) in enumerate(zip(sec, nsec, xyz, strict=True))]
    two = write_bag(tmp_path / "two", "sqlite3", "/p", "geometry_msgs/msg/PoseStamped", mixed)
    with pytest.raises(InputError, match=r"2 frames \(map, odom\)"):
        read_rosbag(two, topic="/p")


def test_a_bag_gives_the_statistics_of_the_same_trajectory_in_csv(tmp_path):
    """The UWB estimate as a source and the mocap trajectory as a reference, each once as
    a bag (ROS 1 source, ROS 2 mcap reference) and once as CSV: the same numbers."""
    sec, nsec, est = track(300, seed=1)
    t = sec.astype(float) + 1e-9 * nsec.astype(float)
    rsec = np.repeat(np.arange(T0 - 1, T0 + 17), 100)
    rnsec = np.tile(np.arange(100) * 10_000_000, 18)
    tr = rsec.astype(float) + 1e-9 * rnsec.astype(float)
    ang = (tr - t[0]) / (t[-1] - t[0] + 0.05) * 2 * np.pi * 299 / 300
    ref = np.column_stack([4 + 3 * np.cos(ang), 5 + 3 * np.sin(ang), np.full(tr.size, 1.0)])
    write_bag(tmp_path / "uwb.bag", "ros1", "/uwb/tag0", "geometry_msgs/msg/PoseStamped",
              [(s, ns, message(ROS1, "geometry_msgs/msg/PoseStamped", s, ns, p))
               for s, ns, p in zip(sec, nsec, est, strict=True)])
    write_bag(tmp_path / "mocap", "mcap", "/vicon/tag0/pose", "geometry_msgs/msg/PoseStamped",
              [(s, ns, message(ROS2, "geometry_msgs/msg/PoseStamped", s, ns, p))
               for s, ns, p in zip(rsec, rnsec, ref, strict=True)])
    pd.DataFrame({"t_s": t, "x_m": est[:, 0], "y_m": est[:, 1], "z_m": est[:, 2]}).to_csv(
        tmp_path / "uwb.csv", index=False)
    pd.DataFrame({"t_s": tr, "x_m": ref[:, 0], "y_m": ref[:, 1], "z_m": ref[:, 2]}).to_csv(
        tmp_path / "mocap.csv", index=False)
    (tmp_path / "campaign.toml").write_text('''
[sources.bag]
system = "uwb"
format = "rosbag"
path = "uwb.bag"
topic = "/uwb/tag0"

[sources.csv]
system = "uwb"
format = "csv"
path = "uwb.csv"

[[mobile]]
name = "bag"
source = "bag"
reference = { path = "mocap", format = "rosbag", topic = "/vicon/tag0/pose" }

[[mobile]]
name = "csv"
source = "csv"
reference = "mocap.csv"
''')
    res = rtls_eval.evaluate(tmp_path / "campaign.toml", models=False)
    a, b = res["bag"], res["csv"]
    assert a.n == b.n == 300
    for k in ("mean", "std", "median", "max", "rmse", "p95", "bias_x", "cov_xy"):
        assert getattr(a.stats, k) == pytest.approx(getattr(b.stats, k), rel=1e-12, abs=1e-15)
    assert a.iso18305.vertical["bias_m"] == pytest.approx(0.1, abs=0.01)
    assert a.iso18305.latency["mean_s"] == pytest.approx(0.007, abs=1e-6)  # record time


def test_manifest_errors_name_the_key(tmp_path):
    (tmp_path / "r.csv").write_text("t_s,x_m,y_m\n0,0,0\n1,1,1\n")
    (tmp_path / "c.toml").write_text('''
[sources.u]
system = "uwb"
format = "csv"
path = "r.csv"

[[mobile]]
name = "m"
source = "u"
reference = { path = "r.csv", format = "rosbag" }
''')
    with pytest.raises(InputError, match=r"mobile.*topic"):
        rtls_eval.load_campaign(tmp_path / "c.toml")


def test_without_the_ros_extra_the_error_says_how_to_install_it(tmp_path, monkeypatch):
    import sys
    for mod in ("rosbags", "rosbags.highlevel", "rosbags.typesys"):
        monkeypatch.setitem(sys.modules, mod, None)  # import fails as if not installed
    with pytest.raises(InputError, match=r"pip install 'rtls-eval\[ros\]'"):
        read_rosbag(tmp_path / "x.bag", topic="/a")
