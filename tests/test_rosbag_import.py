"""ROS bag import: bags written with rosbags' own writers (rosbag2 sqlite3 and MCAP, ROS 1)
import back to the arrays they were made from, on the stated grid with the stated latency."""

import re

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from drake_jointest.config import load_config
from drake_jointest.logs.rosbag_import import BagTopicMap, import_bag, latency_summary
from drake_jointest.validation import ConfigError, DataError

N = np.array([100.0, 100.0])  # planar_2link gear ratios (models/planar_2link/drives.yaml)
G0 = 9.80665
H_NS = 1_000_000  # 1 kHz joint states
T0_NS = 1_700_000_000_123_000_000  # an epoch, as a real driver stamps
NUM = 200

TOPIC_MAP = """
model: planar_2link
joint_states:
  topic: /joint_states
  joint_names: [joint_1, joint_2]
  side: joint
imu:
  topic: /imu
  frame_id: imu_link
  mount: {body: link_2, xyz_m: [0.3, 0.0, 0.02], rpy_rad: [0.0, 0.0, 1.5707963]}
  linear_acceleration: {unit: m/s^2, sign: [1, -1, 1]}
"""


def source_arrays(seed=5):
    rng = np.random.default_rng(seed)
    k = np.arange(NUM)
    q = np.column_stack([0.3 * np.sin(0.02 * k), -0.2 * np.cos(0.03 * k)]) \
        + 1e-4 * rng.standard_normal((NUM, 2))
    tau = rng.normal(scale=20.0, size=(NUM, 2))       # joint side, N m
    # The IMU at 500 Hz, stamped 0.3 ms after every other joint-state tick.
    f = rng.normal(size=(NUM // 2, 3)) + [0.0, 0.0, G0]
    w = rng.normal(size=(NUM // 2, 3))
    return q, tau, f, w


def write_bag(path, fmt, *, shuffle_names=False, imu_stamp_offset_ns=300_000,
              js_jitter_ns=0):
    q, tau, f, w = source_arrays()
    store = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)
    T = store.types
    JointState, Imu = T["sensor_msgs/msg/JointState"], T["sensor_msgs/msg/Imu"]
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Vector3, Quaternion = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]

    def header(ns, frame):
        stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        if fmt == "ros1":
            return Header(seq=0, stamp=stamp, frame_id=frame)
        return Header(stamp=stamp, frame_id=frame)

    serialize = store.serialize_ros1 if fmt == "ros1" else store.serialize_cdr
    messages = []
    for k in range(NUM):
        ns = T0_NS + k * H_NS + (js_jitter_ns if k % 3 == 2 else 0)
        names, order = ["joint_1", "joint_2"], [0, 1]
        if shuffle_names and k % 3 == 1:
            names, order = ["joint_2", "joint_1"], [1, 0]
        msg = JointState(header=header(ns, ""), name=names, position=q[k, order],
                         velocity=np.zeros(0), effort=tau[k, order])
        # Receive times lag by a jittery transport delay: header stamps must win.
        receive_ns = ns + 2_000_000 + (7919 * k) % 900_000
        messages.append(("/joint_states", JointState.__msgtype__, receive_ns,
                         serialize(msg, JointState.__msgtype__)))
    for i in range(NUM // 2):
        ns = T0_NS + 2 * i * H_NS + imu_stamp_offset_ns
        cov = np.zeros(9)
        msg = Imu(header=header(ns, "imu_link"),
                  orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
                  orientation_covariance=np.r_[-1.0, np.zeros(8)],
                  angular_velocity=Vector3(x=w[i, 0], y=w[i, 1], z=w[i, 2]),
                  angular_velocity_covariance=cov,
                  linear_acceleration=Vector3(x=f[i, 0], y=-f[i, 1], z=f[i, 2]),
                  linear_acceleration_covariance=cov)
        messages.append(("/imu", Imu.__msgtype__, ns + 5_000_000,
                         serialize(msg, Imu.__msgtype__)))
    messages.sort(key=lambda m: m[2])
    if fmt == "ros1":
        path = path.with_suffix(".bag")
        with Writer1(path) as writer:
            conns = {t: writer.add_connection(t, mt, typestore=store)
                     for t, mt in {(m[0], m[1]) for m in messages}}
            for topic, _, receive_ns, data in messages:
                writer.write(conns[topic], receive_ns, data)
    else:
        plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
        with Writer2(path, version=9, storage_plugin=plugin) as writer:
            conns = {t: writer.add_connection(t, mt, typestore=store)
                     for t, mt in {(m[0], m[1]) for m in messages}}
            for topic, _, receive_ns, data in messages:
                writer.write(conns[topic], receive_ns, data)
    return path


def topic_map(text=TOPIC_MAP) -> BagTopicMap:
    return load_config(BagTopicMap, data=text)


@pytest.mark.parametrize("fmt", ["sqlite3", "mcap", "ros1"])
def test_bag_imports_to_the_arrays_it_was_made_from(tmp_path, fmt):
    path = write_bag(tmp_path / "run", fmt, shuffle_names=True)
    log = import_bag(path, topic_map())
    q, tau, f, w = source_arrays()
    # Grid: starts at the first instant both topics have a sample (the IMU's 0.3 ms), 1 kHz,
    # ends when the IMU's last sample is the latest common one.
    assert log.meta["time_origin_ns"] == T0_NS + 300_000
    assert log.t.size == NUM - 2 + 1  # ticks 0.3 ms ... 198.3 ms
    np.testing.assert_allclose(log.t, np.arange(log.t.size) * 1e-3, atol=1e-12)
    # Joint states: tick k (stamp + 0.3 ms) holds joint-state sample k (ahead by <= h/2 none,
    # so the sample at or before it), joint side -> motor side x N, names matched per message.
    np.testing.assert_array_equal(log.channels["motor_position"], q[:-1] * N)
    np.testing.assert_array_equal(log.channels["motor_torque"], tau[:-1] / N)
    # IMU at 500 Hz: tick k holds IMU sample k // 2 (stamped 0.3 ms + 2i ms), sign of y undone.
    i = np.arange(log.t.size) // 2
    np.testing.assert_array_equal(log.channels["ee_accel"], f[i])
    np.testing.assert_array_equal(log.channels["ee_gyro"], w[i])
    assert log.meta["accel_mount"] == {"body": "link_2", "xyz_m": [0.3, 0.0, 0.02],
                                       "rpy_rad": [0.0, 0.0, 1.5707963]}
    topics = log.meta["resampling"]["topics"]
    # Ages t_k − stamp: joint states 0.3 ms every tick; the IMU 0 and 1 ms alternately.
    assert topics["/joint_states"]["mean_latency_s"] == pytest.approx(3e-4, abs=1e-9)
    assert topics["/imu"]["max_latency_s"] == pytest.approx(1e-3, abs=1e-9)
    assert topics["/imu"]["mean_latency_s"] == pytest.approx(
        np.mean(np.where(np.arange(log.t.size) % 2, 1e-3, 0.0)), abs=1e-9)
    assert topics["/imu"]["rate_hz"] == pytest.approx(500.0)
    assert "latency mean" in latency_summary(log)
    assert log.meta["joints"] == ["joint_1", "joint_2"]


def test_receive_time_is_used_only_when_asked(tmp_path):
    path = write_bag(tmp_path / "run", "sqlite3")
    header = import_bag(path, topic_map())
    receive = import_bag(path, topic_map(TOPIC_MAP + "time_source: receive\n"))
    # Receive times carry the transport delay and its jitter: another grid origin and other
    # values held at the ticks.
    assert receive.meta["time_origin_ns"] != header.meta["time_origin_ns"]
    assert receive.meta["resampling"]["time_source"] == "receive"


def test_frame_topic_and_joint_mismatches_are_named(tmp_path):
    path = write_bag(tmp_path / "run", "mcap")
    with pytest.raises(DataError, match=r"frame_id 'imu_link', the topic map expects 'tool0'"):
        import_bag(path, topic_map(TOPIC_MAP.replace("frame_id: imu_link", "frame_id: tool0")))
    with pytest.raises(DataError, match=r"no topic '/imu_raw'"):
        import_bag(path, topic_map(TOPIC_MAP.replace("topic: /imu\n", "topic: /imu_raw\n")))
    with pytest.raises(DataError, match=r"joints \['elbow'\] not in the message's names"):
        import_bag(path, topic_map(TOPIC_MAP.replace("[joint_1, joint_2]", "[joint_1, elbow]")))
    with pytest.raises(DataError, match=r"does not exist"):
        import_bag(tmp_path / "nothere", topic_map())
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match=r"empty: not a ROS 2 bag folder \(it holds no "
                                        r"metadata.yaml\)"):
        import_bag(tmp_path / "empty", topic_map())
    with pytest.raises(ConfigError, match=r"time_source"):
        topic_map(TOPIC_MAP + "time_source: wallclock\n")


def test_import_command_reports_the_latency(tmp_path, capsys):
    from drake_jointest.cli import main
    from drake_jointest.logs.format import load_log

    path = write_bag(tmp_path / "run", "sqlite3")
    (tmp_path / "topics.yaml").write_text(TOPIC_MAP)
    out = tmp_path / "log.npz"
    assert main(["import", "--bag", str(path), "--topics", str(tmp_path / "topics.yaml"),
                 "--out", str(out), "--no-sanity-checks"]) == 0
    err = capsys.readouterr().err
    ticks = NUM - 1  # IMU ages 0, 1, 0, 1, ... ms: 99 odd ticks of 199
    assert f"/imu 500 Hz held: latency mean {(ticks // 2) / ticks:.3g} ms, max 1 ms" in err
    log = load_log(out)
    np.testing.assert_array_equal(log.channels["motor_position"], source_arrays()[0][:-1] * N)


def test_a_stamp_late_by_less_than_half_a_tick_counts_for_its_tick(tmp_path):
    # Every third joint state stamped 0.4 ms late: 0.1 ms after its tick (ticks at +0.3 ms),
    # within the h/2 tolerance, so it is still the sample its tick holds.
    path = write_bag(tmp_path / "run", "sqlite3", js_jitter_ns=400_000)
    log = import_bag(path, topic_map())
    np.testing.assert_array_equal(log.channels["motor_position"], source_arrays()[0][:-1] * N)
    ages = np.where(np.arange(log.t.size) % 3 == 2, -1e-4, 3e-4)
    assert log.meta["resampling"]["topics"]["/joint_states"]["mean_latency_s"] == \
        pytest.approx(np.mean(ages), abs=1e-9)


LINK_MAP = TOPIC_MAP + """
link_imus:
  - topic: /link1/imu
    frame_id: imu1
    mount: {body: link_1, xyz_m: [0.25, 0.0, 0.03], rpy_rad: [0.0, 0.0, 0.0]}
  - topic: /link2/imu
    frame_id: imu2
    mount: {body: link_2, xyz_m: [0.2, 0.0, 0.03], rpy_rad: [0.0, 0.0, 0.0]}
    angular_velocity: {unit: deg/s}
    linear_acceleration: {unit: g}
"""
LINK_PERIOD_NS = 4 * H_NS  # 250 Hz, both IMUs on one board (the same stamps)


def link_arrays(seed=9):
    rng = np.random.default_rng(seed)
    M = NUM // 4
    w = rng.normal(size=(2, M, 3))           # the gyro reads z only
    f = rng.normal(size=(2, M, 3)) + [0.0, 0.0, G0]
    return w, f


def write_link_bag(path, fmt, *, clocks=((LINK_PERIOD_NS, 300_000),) * 2):
    """The bag of write_bag with two link IMU topics added (by default 250 Hz, stamped 0.3 ms
    after every fourth joint-state tick, with the end-effector IMU; ``clocks`` per IMU its
    (period, first stamp) in ns after T0); IMU 2 in deg/s and g."""
    from rosbags.highlevel import AnyReader

    base = write_bag(path.with_name(path.name + "_base"), fmt)
    store = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)
    T = store.types
    Imu, Header, Time = T["sensor_msgs/msg/Imu"], T["std_msgs/msg/Header"], \
        T["builtin_interfaces/msg/Time"]
    Vector3, Quaternion = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    serialize = store.serialize_ros1 if fmt == "ros1" else store.serialize_cdr
    with AnyReader([base], default_typestore=store) as reader:
        messages = [(c.topic, c.msgtype, ns, bytes(raw))
                    for c, ns, raw in reader.messages(connections=reader.connections)]
    w, f = link_arrays()
    scale = [(1.0, 1.0), (np.pi / 180.0, G0)]
    for j, (topic, frame) in enumerate([("/link1/imu", "imu1"), ("/link2/imu", "imu2")]):
        w_scale, f_scale = scale[j]
        period_ns, first_ns = clocks[j]
        for i in range(w.shape[1]):
            ns = T0_NS + i * period_ns + first_ns
            stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
            header = (Header(seq=0, stamp=stamp, frame_id=frame) if fmt == "ros1"
                      else Header(stamp=stamp, frame_id=frame))
            raw_w, raw_f = w[j, i] / w_scale, f[j, i] / f_scale
            msg = Imu(header=header, orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
                      orientation_covariance=np.r_[-1.0, np.zeros(8)],
                      angular_velocity=Vector3(x=raw_w[0], y=raw_w[1], z=raw_w[2]),
                      angular_velocity_covariance=np.zeros(9),
                      linear_acceleration=Vector3(x=raw_f[0], y=raw_f[1], z=raw_f[2]),
                      linear_acceleration_covariance=np.zeros(9))
            messages.append((topic, Imu.__msgtype__, ns + 3_000_000,
                             serialize(msg, Imu.__msgtype__)))
    messages.sort(key=lambda m: m[2])
    if fmt == "ros1":
        path = path.with_suffix(".bag")
        writer = Writer1(path)
    else:
        writer = Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP
                         if fmt == "mcap" else StoragePlugin.SQLITE3)
    with writer:
        conns = {t: writer.add_connection(t, mt, typestore=store)
                 for t, mt in dict.fromkeys((m[0], m[1]) for m in messages)}
        for topic, _, receive_ns, data in messages:
            writer.write(conns[topic], receive_ns, data)
    return path


@pytest.mark.parametrize("fmt", ["sqlite3", "ros1"])
def test_link_imus_import_to_the_arrays_they_were_made_from(tmp_path, fmt):
    from drake_jointest.experiments.imu_arm import link_imus_of_log

    log = import_bag(write_link_bag(tmp_path / "run", fmt), topic_map(LINK_MAP))
    w, f = link_arrays()
    # Grid from the latest first sample (the IMUs' 0.3 ms) to the earliest last one (the
    # link IMUs' last stamp, 196.3 ms), 1 kHz: tick k at 0.3 ms + k ms holds IMU sample k // 4.
    assert log.meta["time_origin_ns"] == T0_NS + 300_000
    assert log.t.size == 4 * (w.shape[1] - 1) + 1
    i = np.arange(log.t.size) // 4
    np.testing.assert_allclose(log.channels["link_gyro"], np.column_stack(
        [w[0, i, 2], w[1, i, 2]]), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(log.channels["link_accel"], np.hstack([f[0, i], f[1, i]]),
                               rtol=1e-12, atol=1e-12)
    # The joint states on the same grid: tick k (0.3 ms + k ms) holds joint-state sample k.
    np.testing.assert_array_equal(log.channels["motor_position"],
                                  source_arrays()[0][:log.t.size] * N)
    # A new IMU sample on every fourth row, recorded exactly; the mounts as the IMU configs.
    np.testing.assert_array_equal(log.sample_rows("link_gyro"), np.arange(0, log.t.size, 4))
    assert log.meta["rates"]["link_gyro"] == pytest.approx(250.0)
    imus = link_imus_of_log(log)
    assert [m.body for m in imus.imus] == ["link_1", "link_2"]
    assert imus.imus[1].xyz == [0.2, 0.0, 0.03] and imus.rate_hz == pytest.approx(250.0)


def test_link_imus_on_their_own_clocks_record_rows_per_imu(tmp_path):
    from drake_jointest.logs.format import load_log, save_log

    # IMU 1 at 250 Hz from 0.3 ms, IMU 2 on its own board: 3.7 ms (270 Hz) from 1.1 ms
    clocks = ((LINK_PERIOD_NS, 300_000), (3_700_000, 1_100_000))
    log = import_bag(write_link_bag(tmp_path / "run", "sqlite3", clocks=clocks),
                     topic_map(LINK_MAP))
    w, _ = link_arrays()
    t_ns = log.meta["time_origin_ns"] - T0_NS + np.round(log.t * 1e9).astype(np.int64)
    for name in ("link_gyro", "link_accel"):
        assert log.has_separate_clocks(name)
    got = log.sensor_sample_rows("link_gyro", sensors=2)
    for j, (period_ns, first_ns) in enumerate(clocks):
        stamps = first_ns + period_ns * np.arange(w.shape[1])
        # the latest sample stamped at or before t_k + h/2 (the importer's hold)
        held = np.searchsorted(stamps, t_ns + H_NS // 2, side="right") - 1
        np.testing.assert_array_equal(got[j], np.flatnonzero(np.diff(held, prepend=-1)))
        np.testing.assert_allclose(log.channels["link_gyro"][:, j], w[j, held, 2], rtol=1e-12,
                                   atol=1e-12)
    assert not np.array_equal(got[0], got[1])
    # the slowest IMU's rate for the channels (Log.sample_rows' rule invents no samples)
    assert log.meta["rates"]["link_gyro"] == pytest.approx(250.0, rel=1e-6)
    back = load_log(save_log(tmp_path / "run.npz", log))
    for j in range(2):
        np.testing.assert_array_equal(back.sensor_sample_rows("link_accel", sensors=2)[j],
                                      got[j])


def test_link_imu_map_refusals(tmp_path):
    with pytest.raises(ConfigError, match=r"link_imus\[1\]\.topic '/imu' is mapped twice"):
        topic_map(LINK_MAP.replace("/link2/imu", "/imu"))
    with pytest.raises(ConfigError, match=r"give a mount for every IMU or for none"):
        topic_map(LINK_MAP.replace(
            "    mount: {body: link_1, xyz_m: [0.25, 0.0, 0.03], rpy_rad: [0.0, 0.0, 0.0]}\n",
            ""))
    path = write_link_bag(tmp_path / "run", "mcap")
    with pytest.raises(DataError, match=r"/link2/imu: frame_id 'imu2', the topic map expects"):
        import_bag(path, topic_map(LINK_MAP.replace("frame_id: imu2", "frame_id: wrist")))


@pytest.mark.parametrize("field, unit, si, expected", [
    ("joint_states.position", "deg/s", "rad/s", "rad"),
    ("joint_states.effort", "m/s^2", "m/s^2", "N\\*m"),
    ("imu.linear_acceleration", "deg", "rad", "m/s\\^2"),
])
def test_a_unit_of_the_wrong_dimension_is_named(field, unit, si, expected):
    # the conversion's unit is checked against what the message field holds
    from drake_jointest.logs.rosbag_import import ImuTopic, JointStateTopic
    from drake_jointest.logs.units import AxisConversion

    group, name = field.split(".")
    topic = JointStateTopic() if group == "joint_states" else ImuTopic()
    setattr(topic, name, AxisConversion(unit=unit))
    with pytest.raises(ConfigError, match=rf"x\.{name}\.unit '{re.escape(unit)}' converts "
                                          rf"to {re.escape(si)}, not {expected}"):
        topic.validate("x")
