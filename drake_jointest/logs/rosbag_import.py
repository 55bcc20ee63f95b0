"""Importing a ROS bag (rosbag2 sqlite3 or MCAP, ROS 1 ``.bag``) into a sensor log.

Read through the pure-Python ``rosbags`` library (no ROS installation). A
:class:`BagTopicMap` (YAML, :func:`load_topic_map`; docs/column_map.md) names the topics:

* ``joint_states``: a ``sensor_msgs/JointState`` topic; ``position`` -> ``motor_position``,
  ``effort`` -> ``motor_torque`` (when present), each through an
  :class:`~drake_jointest.logs.units.AxisConversion` and, on the joint side (what
  ``robot_state_publisher`` setups publish), to the motor with the model's gear ratios. The
  message's joint names are matched to the model's joints by ``joint_names`` (model order), so
  a driver that publishes them in another order, or changes the order between messages, is
  read correctly.
* ``imu``: a ``sensor_msgs/Imu`` topic; ``linear_acceleration`` -> ``ee_accel`` (specific
  force in the message's frame), ``angular_velocity`` -> ``ee_gyro`` unless the message says
  it has none (``angular_velocity_covariance[0] == -1``, the ROS convention). The message's
  frame S is placed on the robot by ``mount`` (X_BS: body, xyz, rpy), recorded as
  ``meta["accel_mount"]``; ``frame_id`` (if given) must match the messages' header.
* ``link_imus``: one ``sensor_msgs/Imu`` topic per link IMU (Wang et al. 2013), in the order
  of the log's IMUs, mapped as the end-effector IMU: ``angular_velocity.z`` (the gyro axis,
  along the joint axis) -> that IMU's column of ``link_gyro``, ``linear_acceleration`` -> its
  three columns of ``link_accel``, both in the message's frame; the mounts (all or none)
  become ``meta["link_imus"]``, and the rows that hold a new IMU sample
  ``meta["sample_rows"]``: one set when the IMUs share their stamps (one board), else one
  set per IMU (each on its own clock, :meth:`~drake_jointest.logs.format.Log.sensor_sample_rows`).

Time: **header stamps** by default. A driver stamps a message when the sensor was sampled;
the bag's receive time adds the transport and the recorder's scheduling (milliseconds of
jitter, different per topic), which would shift the accelerometer against the encoders — the
very timing the estimator's fusion depends on. ``time_source: receive`` is for drivers that
leave the stamp at zero (refused otherwise, naming the topic).

Resampling onto the nominal grid t_k = t_0 + k h (h = 1 / ``sample_rate_hz``, default the
JointState topic's median rate; t_0 the first instant every topic has a sample, the end the
last instant every topic still has one): each channel takes the **latest sample stamped at or
before t_k + h/2** (zero-order hold, as :class:`~drake_jointest.logs.playback.LogPlayback`
treats a jittered timestamp). It never uses a sample from more than half a tick ahead, so a
causal estimator sees no future data; the cost is the age of the held sample, t_k − stamp,
reported per topic (mean and max, in ``meta["resampling"]`` and by ``import`` on stderr): about
half a topic period for a topic slower than the grid, near 0 for one on the grid (down to
−h/2 for a sample stamped just after its tick).

No ``from __future__ import annotations`` here: the dataclasses are YAML-loaded.
"""

import dataclasses as dc
import math
import os
import typing
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from drake_jointest.config import dump_config, load_config
from drake_jointest.logs.csv_import import (
    GYRO_AXIS,
    AccelMountDeclaration,
    check_link_imu_mounts,
    gear_ratios,
    link_imu_channels,
)
from drake_jointest.logs.format import DEFAULT_UNITS, Log, make_meta, validate_log
from drake_jointest.logs.held_samples import rows_from_counter
from drake_jointest.logs.units import SIDES, AxisConversion, to_motor_side
from drake_jointest.validation import ConfigError, DataError, require_choice

TIME_SOURCES = ("header", "receive")
#: The role of link IMU i in :func:`read_bag`'s result is LINK_ROLE + str(i).
LINK_ROLE = "link_imu_"
RESAMPLING_RULE = ("zero-order hold: the latest sample stamped at or before t_k + h/2 on the "
                   "grid t_k = t_0 + k h")


@dc.dataclass
class JointStateTopic:
    """A ``sensor_msgs/JointState`` topic."""

    topic: str = "/joint_states"
    #: The message's joint names in the model's joint order ([] = the first n in message order).
    joint_names: list[str] = dc.field(default_factory=list)
    #: Where the positions and efforts are measured: "joint" (ROS' usual) or "motor".
    side: str = "joint"
    position: AxisConversion = dc.field(default_factory=lambda: AxisConversion(unit="rad"))
    effort: AxisConversion = dc.field(default_factory=lambda: AxisConversion(unit="N*m"))
    #: Read ``effort`` as motor_torque when the messages carry it.
    use_effort: bool = True

    def validate(self, prefix: str) -> None:
        if not self.topic:
            raise ConfigError(f"{prefix}.topic must name a topic, got ''")
        require_choice(f"{prefix}.side", self.side, SIDES)
        if len(set(self.joint_names)) != len(self.joint_names):
            raise ConfigError(f"{prefix}.joint_names has duplicates: {self.joint_names}")
        self.position.validate_as(f"{prefix}.position", "rad")
        self.effort.validate_as(f"{prefix}.effort", "N*m")


@dc.dataclass
class ImuTopic:
    """A ``sensor_msgs/Imu`` topic: the end-effector accelerometer (and gyroscope)."""

    topic: str = "/imu/data"
    #: The header frame_id the messages must carry ("" = not checked).
    frame_id: str = ""
    #: The pose of the message's frame S on the robot (X_BS), stored as meta["accel_mount"].
    mount: Optional[AccelMountDeclaration] = None
    linear_acceleration: AxisConversion = dc.field(
        default_factory=lambda: AxisConversion(unit="m/s^2"))

    def validate(self, prefix: str) -> None:
        if not self.topic:
            raise ConfigError(f"{prefix}.topic must name a topic, got ''")
        if self.mount is not None:
            self.mount.validate(f"{prefix}.mount")
        self.linear_acceleration.validate_as(f"{prefix}.linear_acceleration", "m/s^2")


@dc.dataclass
class LinkImuTopic(ImuTopic):
    """A ``sensor_msgs/Imu`` topic of one link IMU: its accelerometer as for :class:`ImuTopic`
    (``mount`` is the pose of the message's frame S on its link, X_BS, for meta["link_imus"])
    and its gyro rate about the frame's z axis (see the module doc)."""

    topic: str = ""
    #: The conversion of angular_velocity.z.
    angular_velocity: AxisConversion = dc.field(
        default_factory=lambda: AxisConversion(unit="rad/s"))

    def validate(self, prefix: str) -> None:
        super().validate(prefix)
        self.angular_velocity.validate_as(f"{prefix}.angular_velocity", "rad/s")


@dc.dataclass
class BagTopicMap:
    """Which topics of a bag become which log channels (see the module doc)."""

    #: What a file of this schema is called in messages (config.config_kind).
    CONFIG_KIND: typing.ClassVar[str] = "topic map"

    #: The robot model (meta["model"]; its gear ratios for joint-side values).
    model: str = ""
    #: "header" (default: sampling instants) or "receive" (the bag's record time).
    time_source: str = "header"
    #: The nominal grid rate [Hz] (0 = the JointState topic's median rate).
    sample_rate_hz: float = 0.0
    joint_states: JointStateTopic = dc.field(default_factory=JointStateTopic)
    imu: Optional[ImuTopic] = None
    #: One topic per link IMU, in the log's IMU order (link_gyro column i, link_accel 3i..3i+2).
    link_imus: list[LinkImuTopic] = dc.field(default_factory=list)
    #: Rated motor torques [N m] for the sanity checks (one, or one per joint; [] = unknown).
    rated_torque_nm: list[float] = dc.field(default_factory=list)

    def validate(self, prefix: str = "") -> None:
        p = f"{prefix}." if prefix else ""
        require_choice(f"{p}time_source", self.time_source, TIME_SOURCES)
        if not (math.isfinite(self.sample_rate_hz) and self.sample_rate_hz >= 0.0):
            raise ConfigError(f"{p}sample_rate_hz must be >= 0, got {self.sample_rate_hz!r}")
        if not all(math.isfinite(r) and r > 0.0 for r in self.rated_torque_nm):
            raise ConfigError(f"{p}rated_torque_nm must be positive, got "
                              f"{self.rated_torque_nm!r}")
        self.joint_states.validate(f"{p}joint_states")
        if self.joint_states.side == "joint" and not self.model:
            raise ConfigError(f"{p}joint_states.side 'joint' needs the map's model (its gear "
                              f"ratios), got model ''")
        if self.imu is not None:
            self.imu.validate(f"{p}imu")
        topics = [self.joint_states.topic] + ([self.imu.topic] if self.imu else [])
        for i, link in enumerate(self.link_imus):
            link.validate(f"{p}link_imus[{i}]")
            if link.topic in topics:
                raise ConfigError(f"{p}link_imus[{i}].topic {link.topic!r} is mapped twice")
            topics.append(link.topic)
        check_link_imu_mounts(f"{p}link_imus", [link.mount for link in self.link_imus])

    def imu_topic(self, role: str):
        """The ImuTopic or LinkImuTopic of ``role`` ("imu" or "link_imu_<i>")."""
        if role == "imu":
            return self.imu
        return self.link_imus[int(role[len(LINK_ROLE):])]


def load_topic_map(filename: str | os.PathLike) -> BagTopicMap:
    """Loads and validates a topic map YAML file (ConfigError names the field)."""
    return load_config(BagTopicMap, filename=filename)


@dc.dataclass
class TopicSamples:
    """One topic's samples: times [s since the epoch of the bag] and values (T, width)."""

    t: np.ndarray
    values: dict[str, np.ndarray]


def _stamp_seconds(header, receive_ns: int, time_source: str, topic: str) -> int:
    if time_source == "receive":
        return receive_ns
    ns = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
    if ns == 0:
        raise DataError(f"topic {topic}: a message has a zero header stamp (the driver does "
                        f"not stamp); use time_source: receive")
    return ns


def read_bag(path: str | os.PathLike, topic_map: BagTopicMap, *,
             joint_names: Sequence[str]) -> dict[str, TopicSamples]:
    """The raw samples of the mapped topics, in message order, keyed by role ("joint_states",
    "imu", "link_imu_<i>"). ``joint_names`` are the model's joint names (the default
    mapping)."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    if not path.exists():
        raise DataError(f"bag {path} does not exist")
    if path.suffix in (".mcap", ".db3") and (path.parent / "metadata.yaml").is_file():
        path = path.parent  # a rosbag2 storage file: its folder is the bag
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        raise DataError(f"{path}: not a ROS 2 bag folder (it holds no metadata.yaml)")
    roles = {topic_map.joint_states.topic: "joint_states"}
    if topic_map.imu is not None:
        roles[topic_map.imu.topic] = "imu"
    for i, link in enumerate(topic_map.link_imus):
        roles[link.topic] = f"{LINK_ROLE}{i}"
    wanted = list(topic_map.joint_states.joint_names or joint_names)
    stamps: dict[str, list[int]] = {role: [] for role in roles.values()}
    rows: dict[str, dict[str, list]] = {role: {} for role in roles.values()}
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        with reader:
            available = {c.topic: c.msgtype for c in reader.connections}
            for topic, role in roles.items():
                expected = ("sensor_msgs/msg/JointState" if role == "joint_states"
                            else "sensor_msgs/msg/Imu")
                if topic not in available:
                    raise DataError(f"{path}: no topic {topic!r}; the bag has "
                                    f"{sorted(available)}")
                if available[topic] != expected:
                    raise DataError(f"{path}: topic {topic!r} is {available[topic]}, not "
                                    f"{expected}")
            connections = [c for c in reader.connections if c.topic in roles]
            index_of: dict[tuple, np.ndarray] = {}
            for connection, receive_ns, raw in reader.messages(connections=connections):
                role = roles[connection.topic]
                msg = reader.deserialize(raw, connection.msgtype)
                stamps[role].append(_stamp_seconds(msg.header, receive_ns,
                                                   topic_map.time_source, connection.topic))
                if role == "joint_states":
                    names = tuple(msg.name)
                    if names not in index_of:
                        missing = [n for n in wanted if n not in names]
                        if missing:
                            raise DataError(f"{path}: topic {connection.topic}: joints "
                                            f"{missing} not in the message's names "
                                            f"{list(names)}")
                        index_of[names] = np.array([names.index(n) for n in wanted])
                    idx = index_of[names]
                    rows[role].setdefault("position", []).append(
                        np.asarray(msg.position, float)[idx])
                    effort = np.asarray(msg.effort, float)
                    if topic_map.joint_states.use_effort and effort.size == len(names):
                        rows[role].setdefault("effort", []).append(effort[idx])
                else:
                    spec = topic_map.imu_topic(role)
                    if spec.frame_id and msg.header.frame_id != spec.frame_id:
                        raise DataError(f"{path}: topic {connection.topic}: frame_id "
                                        f"{msg.header.frame_id!r}, the topic map expects "
                                        f"{spec.frame_id!r}")
                    a, w = msg.linear_acceleration, msg.angular_velocity
                    rows[role].setdefault("linear_acceleration", []).append([a.x, a.y, a.z])
                    if msg.angular_velocity_covariance[0] != -1.0:
                        rows[role].setdefault("angular_velocity", []).append([w.x, w.y, w.z])
    except AnyReaderError as e:
        raise DataError(f"{path}: not a readable ROS bag ({e})") from None
    samples = {}
    for role, times in stamps.items():
        if len(times) < 2:
            raise DataError(f"{path}: topic for {role} has {len(times)} messages; need >= 2")
        values = {}
        for key, value in rows[role].items():
            if len(value) != len(times):
                raise DataError(f"{path}: {role}.{key} is in {len(value)} of {len(times)} "
                                f"messages (present in every message or none)")
            values[key] = np.asarray(value, dtype=float)
        t_ns = np.asarray(times, dtype=np.int64)
        order = np.argsort(t_ns, kind="stable")  # receive order may differ from stamp order
        samples[role] = TopicSamples(t=t_ns[order], values={k: v[order]
                                                             for k, v in values.items()})
    return samples


def hold_onto_grid(t_ns: np.ndarray, grid_ns: np.ndarray, tolerance_ns: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(index of the sample each tick holds, its age t_k − stamp [ns]): the latest sample with
    stamp <= t_k + tolerance."""
    index = np.searchsorted(t_ns, grid_ns + tolerance_ns, side="right") - 1
    if np.any(index < 0):
        raise DataError("a grid tick precedes the topic's first sample")
    return index, grid_ns - t_ns[index]


def import_bag(path: str | os.PathLike, topic_map: BagTopicMap, *,
               sanity_checks: bool = False) -> Log:
    """Reads the bag at ``path`` into a validated Log on the nominal grid (module doc).

    ``meta["resampling"]`` records the rule and, per topic, its rate and the latency the hold
    adds (mean and max of t_k − stamp, seconds).
    """
    topic_map.validate()
    joint_names: list[str] = []
    N = None
    if topic_map.model:
        from drake_jointest.plant.rigid import MakeRigidRobot

        joint_names = [j.name() for j in MakeRigidRobot(topic_map.model).joints]
        N = gear_ratios(topic_map.model)
    elif not topic_map.joint_states.joint_names:
        raise ConfigError("joint_states.joint_names must list the joints when the map names "
                          "no model")
    samples = read_bag(path, topic_map, joint_names=joint_names)
    rates = {role: 1e9 / float(np.median(np.diff(s.t))) for role, s in samples.items()}
    rate = topic_map.sample_rate_hz or rates["joint_states"]
    h_ns = 1e9 / rate
    t0 = max(int(s.t[0]) for s in samples.values())
    t_end = min(int(s.t[-1]) for s in samples.values())
    count = math.floor((t_end - t0) / h_ns + 1e-9) + 1
    if count < 2:
        raise DataError(f"{path}: the topics overlap for less than two ticks of "
                        f"{1e3 / rate:.3g} ms")
    grid_ns = t0 + np.rint(np.arange(count) * h_ns).astype(np.int64)
    tolerance = int(h_ns // 2)
    channels: dict[str, np.ndarray] = {}
    resampling: dict = {"rule": RESAMPLING_RULE, "time_source": topic_map.time_source,
                        "grid_rate_hz": rate, "topics": {}}
    channel_rates: dict[str, float] = {}
    links: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (gyro z, accel, held index)
    for role, s in samples.items():
        index, age_ns = hold_onto_grid(s.t, grid_ns, tolerance)
        topic = (topic_map.joint_states.topic if role == "joint_states"
                 else topic_map.imu_topic(role).topic)
        resampling["topics"][topic] = {"rate_hz": rates[role],
                                       "mean_latency_s": float(np.mean(age_ns)) * 1e-9,
                                       "max_latency_s": float(np.max(age_ns)) * 1e-9}
        held = {k: v[index] for k, v in s.values.items()}
        if role == "joint_states":
            js = topic_map.joint_states
            q = js.position.convert(held["position"], "joint_states.position")
            channels["motor_position"] = (to_motor_side("motor_position", q, side=js.side,
                                                        gear_ratio=N) if N is not None else q)
            if "effort" in held:
                tau = js.effort.convert(held["effort"], "joint_states.effort")
                channels["motor_torque"] = (to_motor_side("motor_torque", tau, side=js.side,
                                                          gear_ratio=N) if N is not None
                                            else tau)
            for name in ("motor_position", "motor_torque"):
                if name in channels:
                    channel_rates[name] = rates[role]
        elif role.startswith(LINK_ROLE):
            spec = topic_map.imu_topic(role)
            if "angular_velocity" not in held:
                raise DataError(f"{path}: topic {topic}: the messages carry no angular "
                                f"velocity (angular_velocity_covariance[0] = -1), needed for "
                                f"link_gyro")
            gyro = spec.angular_velocity.convert(
                held["angular_velocity"][:, GYRO_AXIS:GYRO_AXIS + 1], f"{role}.angular_velocity")
            accel = spec.linear_acceleration.convert(held["linear_acceleration"],
                                                     f"{role}.linear_acceleration")
            links.append((gyro, accel, index))
        else:
            channels["ee_accel"] = topic_map.imu.linear_acceleration.convert(
                held["linear_acceleration"], "imu.linear_acceleration")
            channel_rates["ee_accel"] = rates[role]
            if "angular_velocity" in held:
                channels["ee_gyro"] = held["angular_velocity"]
                channel_rates["ee_gyro"] = rates[role]
    extra = {}
    if links:
        link_rates = [rates[f"{LINK_ROLE}{i}"] for i in range(len(links))]
        # The rows that hold a new sample, exactly (the rule of a clock from t = 0 would
        # guess them): where the held message changes. One set for the channels when every
        # IMU's rows agree (one board), else one per IMU (each on its own clock).
        new_rows = [rows_from_counter(index, name=topic_map.imu_topic(f"{LINK_ROLE}{i}").topic)
                    for i, (_, _, index) in enumerate(links)]
        same = all(np.array_equal(r, new_rows[0]) for r in new_rows)
        # The slowest IMU's rate: Log.sample_rows' rule must not invent samples of a slower one.
        imu_channels, imu_rates, extra = link_imu_channels(
            [g for g, _, _ in links], [a for _, a, _ in links],
            mounts=[link.mount for link in topic_map.link_imus], rate_hz=min(link_rates),
            sample_rows=new_rows[0] if same else new_rows)
        channels.update(imu_channels)
        channel_rates.update(imu_rates)
    if topic_map.imu is not None and topic_map.imu.mount is not None:
        extra["accel_mount"] = topic_map.imu.mount.as_meta()
    if topic_map.rated_torque_nm:
        extra["rated_torque_nm"] = list(topic_map.rated_torque_nm)
    if joint_names:
        extra["joints"] = joint_names
    units = {name: DEFAULT_UNITS.get(name, "") for name in channels}
    units["ee_gyro"] = "rad/s"
    units = {k: v for k, v in units.items() if k in channels}
    meta = make_meta(units=units, rates=channel_rates, model=topic_map.model or None,
                     source=str(path), topic_map=dump_config(topic_map),
                     time_origin_ns=int(t0), sample_rate_hz=rate, resampling=resampling,
                     **extra)
    log = Log(t=(grid_ns - t0) * 1e-9, channels=channels, meta=meta)
    validate_log(log, allow_nonfinite=False, source=str(path))
    if sanity_checks:
        from drake_jointest.logs.sanity import check_log

        check_log(log, source=str(path))
    return log


def latency_summary(log: Log) -> str:
    """One line: each topic's rate and the mean / max latency its hold adds (ms)."""
    topics = log.meta.get("resampling", {}).get("topics", {})
    return "; ".join(f"{topic} {v['rate_hz']:.5g} Hz held: latency mean "
                     f"{1e3 * v['mean_latency_s']:.3g} ms, max {1e3 * v['max_latency_s']:.3g} ms"
                     for topic, v in topics.items())
