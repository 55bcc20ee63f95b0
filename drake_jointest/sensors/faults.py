"""Sensor fault injection and the estimator-side defences against it.

Faults (all seeded, all configured in :class:`FaultConfig`):

* accelerometer dropouts: a random fraction of the ``ee_accel`` samples, and bursts
  ``[start_s, duration_s]``, become NaN (= missing for every estimator);
* accelerometer spikes: a random fraction of the samples get ``accel_spike_sigma`` σ_a added on
  every axis with a random sign, σ_a = noise_density·√rate (the sensor's per-sample noise,
  :func:`drake_jointest.sensors.noise.white_noise_std`);
* accelerometer saturation: the reading is clipped to ±``accel_saturation_range``;
* encoder glitches ``[start_s, duration_s, joint, counts]``: ``counts`` wrong counts added to
  one motor encoder during the burst;
* gyro bias steps ``[time_s, joint, step]``: the ``link_gyro`` bias of one IMU jumps by
  ``step`` rad/s at ``time_s`` (cumulative).

One kernel, two front ends. :func:`fault_rows` gives the fault pattern of the samples with
indices ``k`` and times ``t`` (random draws are a pure function of (seed, k), counter based
like the sensors' noise); :func:`apply_rows` applies it. :func:`apply_faults` runs both over
logged arrays; :class:`SensorFaultInjector` runs them on one sample per tick in a diagram. So
the batch and the system give the same numbers by construction (tests/test_faults.py checks).

The defences against these faults belong to the estimator, not to the injector: saturation
detection and the chi-square innovation gate live in :mod:`drake_jointest.estimators.gating`
and run inside the IDK step (``IdkConfig.gate``, ``IdkConfig.accel_full_scale``).
"""

import dataclasses as dc
import math

import numpy as np
from pydrake.systems.framework import DiagramBuilder, LeafSystem, OutputPort

from drake_jointest.sensors.config import SensorsConfig
from drake_jointest.sensors.noise import stream_id, white_noise_std
from drake_jointest.validation import (
    ConfigError,
    require_finite,
    require_nonnegative,
    require_positive,
)

ACCEL, ENCODER, GYRO = "ee_accel", "motor_position", "link_gyro"
#: The channels a fault can touch.
FAULT_CHANNELS = (ACCEL, ENCODER, GYRO)
#: Columns of the ``fault_flags`` output and of :attr:`FaultRecord.flags`.
FLAG_NAMES = ("accel_dropout", "accel_spike", "accel_clipped", "encoder_glitch",
              "gyro_bias_stepped")
#: Rows per block of the counter-based uniform draws.
_BLOCK = 4096


@dc.dataclass
class FaultConfig:
    """Which faults to inject (all off by default). Times are on the channel's clock [s]."""

    #: Fraction of accelerometer samples dropped at random (NaN), in [0, 1).
    accel_dropout_fraction: float = 0.0
    #: Dropout bursts, each [start_s, duration_s]: samples with start <= t < start + duration.
    accel_dropout_bursts: list[list[float]] = dc.field(default_factory=list)
    #: Fraction of accelerometer samples with a spike, in [0, 1).
    accel_spike_fraction: float = 0.0
    #: Spike size per axis in σ_a of the accelerometer's per-sample noise.
    accel_spike_sigma: float = 10.0
    #: Clip the accelerometer at ±this [m/s²] (a smaller range than the device's); 0 = off.
    accel_saturation_range: float = 0.0
    #: Encoder glitches, each [start_s, duration_s, joint, counts].
    encoder_glitches: list[list[float]] = dc.field(default_factory=list)
    #: Gyro bias steps, each [time_s, joint, step_rad_s].
    gyro_bias_steps: list[list[float]] = dc.field(default_factory=list)
    seed: int = 0

    def validate(self, prefix: str = "faults") -> None:
        p = f"{prefix}." if prefix else ""
        for name in ("accel_dropout_fraction", "accel_spike_fraction"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v < 1.0):
                raise ConfigError(f"{p}{name} must lie in [0, 1), got {v!r}")
        require_nonnegative(f"{p}accel_spike_sigma", self.accel_spike_sigma)
        require_nonnegative(f"{p}accel_saturation_range", self.accel_saturation_range)
        for name, width in (("accel_dropout_bursts", 2), ("encoder_glitches", 4),
                            ("gyro_bias_steps", 3)):
            for i, row in enumerate(getattr(self, name)):
                field = f"{p}{name}[{i}]"
                if len(row) != width:
                    raise ConfigError(f"{field} must have {width} numbers, got {row!r}")
                require_finite(field, row)
                if name != "gyro_bias_steps" and row[1] <= 0.0:
                    raise ConfigError(f"{field}: duration must be > 0, got {row[1]!r}")
                if name != "accel_dropout_bursts":
                    j = row[2] if name == "encoder_glitches" else row[1]
                    if j != int(j) or j < 0:
                        raise ConfigError(f"{field}: joint must be an index >= 0, got {j!r}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ConfigError(f"{p}seed must be a non-negative integer, got {self.seed!r}")


@dc.dataclass
class FaultRecord:
    """What was injected where: one row per sample, columns :data:`FLAG_NAMES` (bool)."""

    flags: np.ndarray

    def __getitem__(self, name: str) -> np.ndarray:
        """The (T,) column of flag ``name`` (one of :data:`FLAG_NAMES`)."""
        if name not in FLAG_NAMES:
            raise KeyError(f"no fault flag {name!r}; flags: {list(FLAG_NAMES)}")
        return self.flags[:, FLAG_NAMES.index(name)]

    def counts(self) -> dict[str, int]:
        return {name: int(self.flags[:, i].sum()) for i, name in enumerate(FLAG_NAMES)}


@dc.dataclass(frozen=True)
class FaultRows:
    """The fault pattern of m samples (arrays with m rows)."""

    accel_missing: np.ndarray   # (m,) bool: dropout (random or burst)
    accel_spike: np.ndarray     # (m, 3) additive [m/s²], 0 where no spike
    encoder_offset: np.ndarray  # (m, n_enc) additive [rad at the motor]
    gyro_offset: np.ndarray     # (m, n_gyro) additive [rad/s]


class FaultPattern:
    """The configured faults resolved against the sensors (σ_a, counts per revolution) and
    the channel widths; :meth:`rows` gives the pattern of any samples."""

    def __init__(self, *, config: FaultConfig, sensor_config: SensorsConfig,
                 widths: dict[str, int]):
        config.validate("faults")
        self.config = config
        self.widths = dict(widths)
        acc = sensor_config.ee_accel
        self.sigma_a = float(white_noise_std(acc.noise_density, acc.rate_hz))
        if config.accel_spike_fraction > 0 and self.sigma_a == 0.0:
            raise ConfigError("faults.accel_spike_fraction > 0 needs an accelerometer with "
                              "noise (sensors.ee_accel.noise_density = 0 gives σ_a = 0)")
        self.count = 2.0 * math.pi / sensor_config.encoder.counts_per_revolution
        for name, rows, col in (("encoder_glitches", config.encoder_glitches, 2),
                                ("gyro_bias_steps", config.gyro_bias_steps, 1)):
            channel = ENCODER if name == "encoder_glitches" else GYRO
            for i, row in enumerate(rows):
                if int(row[col]) >= self.widths.get(channel, 0):
                    raise ConfigError(f"faults.{name}[{i}]: joint {int(row[col])} but channel "
                                      f"{channel!r} has {self.widths.get(channel, 0)} entries")
        self._seed = config.seed
        self._stream = stream_id("sensor_faults")
        self._block_index, self._block = -1, np.empty((0, 5))

    def _uniform_block(self, b: int) -> np.ndarray:
        if b != self._block_index:
            rng = np.random.Generator(np.random.PCG64(
                np.random.SeedSequence([self._seed, self._stream, b])))
            self._block, self._block_index = rng.random((_BLOCK, 5)), b
        return self._block

    def uniforms(self, k: np.ndarray) -> np.ndarray:
        """(m, 5) uniform draws of samples k: [dropout, spike, sign x, sign y, sign z]."""
        out = np.empty((k.size, 5))
        blocks = k // _BLOCK
        for b in np.unique(blocks):
            sel = blocks == b
            out[sel] = self._uniform_block(int(b))[k[sel] % _BLOCK]
        return out

    def rows(self, k: np.ndarray, t: np.ndarray) -> FaultRows:
        """The pattern of samples with indices ``k`` (m,) at times ``t`` (m,)."""
        c = self.config
        k = np.asarray(k, dtype=np.int64)
        t = np.asarray(t, dtype=float)
        u = self.uniforms(k)
        missing = u[:, 0] < c.accel_dropout_fraction
        for start, duration in c.accel_dropout_bursts:
            missing |= (t >= start) & (t < start + duration)
        spiked = u[:, 1] < c.accel_spike_fraction
        spike = np.where(spiked[:, None],
                         c.accel_spike_sigma * self.sigma_a * np.sign(u[:, 2:5] - 0.5), 0.0)
        enc = np.zeros((k.size, self.widths.get(ENCODER, 0)))
        for start, duration, joint, counts in c.encoder_glitches:
            on = (t >= start) & (t < start + duration)
            enc[on, int(joint)] += counts * self.count
        gyro = np.zeros((k.size, self.widths.get(GYRO, 0)))
        for time, joint, step in c.gyro_bias_steps:
            gyro[t >= time, int(joint)] += step
        return FaultRows(accel_missing=missing, accel_spike=spike, encoder_offset=enc,
                         gyro_offset=gyro)


def apply_rows(values: dict[str, np.ndarray], rows: FaultRows, config: FaultConfig
               ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The kernel: ``values`` (channel -> (m, w)) with the faults of ``rows`` applied.

    Order for the accelerometer: spike, then clip (the ADC saturates whatever the cause),
    then dropout. Returns (new values, flags (m, len(FLAG_NAMES)) bool); channels that are
    not in :data:`FAULT_CHANNELS` pass through unchanged.
    """
    out = dict(values)
    m = rows.accel_missing.shape[0]
    flags = np.zeros((m, len(FLAG_NAMES)), dtype=bool)
    if ACCEL in values:
        a = values[ACCEL] + rows.accel_spike
        flags[:, 1] = rows.accel_spike.any(axis=1)
        r = config.accel_saturation_range
        if r > 0.0:
            flags[:, 2] = (np.abs(a) >= r).any(axis=1)
            a = np.clip(a, -r, r)
        a[rows.accel_missing] = np.nan
        flags[:, 0] = rows.accel_missing
        out[ACCEL] = a
    if ENCODER in values:
        out[ENCODER] = values[ENCODER] + rows.encoder_offset
        flags[:, 3] = (rows.encoder_offset != 0.0).any(axis=1)
    if GYRO in values:
        out[GYRO] = values[GYRO] + rows.gyro_offset
        flags[:, 4] = (rows.gyro_offset != 0.0).any(axis=1)
    return out, flags


def apply_faults(channels: dict[str, np.ndarray], t: np.ndarray, config: FaultConfig, *,
                 sensor_config: SensorsConfig) -> tuple[dict[str, np.ndarray], FaultRecord]:
    """Injects the faults of ``config`` into logged ``channels`` (name -> (T, w)) sampled at
    ``t`` (T,); sample k is fault index k. Returns (faulted copies, what was injected)."""
    t = np.asarray(t, dtype=float)
    values = {name: np.asarray(v, dtype=float) for name, v in channels.items()}
    pattern = FaultPattern(config=config, sensor_config=sensor_config,
                           widths={name: v.shape[1] for name, v in values.items()})
    out, flags = apply_rows(values, pattern.rows(np.arange(t.size), t), config)
    return out, FaultRecord(flags=flags)


class SensorFaultInjector(LeafSystem):
    """Injects :class:`FaultConfig` faults into sensor bus signals, one sample per tick.

    .. pydrake_system::

        name: SensorFaultInjector
        input_ports:
        - <channel 0> (e.g. ee_accel)
        - ...
        output_ports:
        - <channel 0> (e.g. ee_accel)
        - ...
        - fault_flags

    One input and one same-name, same-width output per channel given at construction
    (channels other than ``ee_accel``, ``motor_position``, ``link_gyro`` pass through, which
    keeps a bus aligned: route every channel an estimator reads through the injector).
    ``fault_flags`` (5) = the :data:`FLAG_NAMES` of the last sample (1.0 / 0.0).

    Periodic update every ``time_step`` (offset 0): tick k at time t_k reads the inputs and
    stores the faulted values of fault index k (the step counter is discrete state, so the
    random pattern lives in the context). Outputs are state, so they appear one tick later
    (like any discrete sensor stage); an initialization event fills them at t = 0 without
    consuming a tick. The fault pattern is that of :func:`apply_faults` applied to the signal
    sampled at the ticks (same kernel).
    """

    def __init__(self, *, config: FaultConfig, sensor_config: SensorsConfig,
                 widths: dict[str, int], time_step: float):
        super().__init__()
        require_positive("time_step", time_step)
        if not widths:
            raise ConfigError("SensorFaultInjector needs at least one channel, got {}")
        self._config = config
        self._pattern = FaultPattern(config=config, sensor_config=sensor_config, widths=widths)
        self._names = list(widths)
        self._inputs = [self.DeclareVectorInputPort(name, w) for name, w in widths.items()]
        self._groups = [self.DeclareDiscreteState(w) for w in widths.values()]
        for name, group in zip(self._names, self._groups):
            self.DeclareStateOutputPort(name, group)
        self._flags = self.DeclareDiscreteState(len(FLAG_NAMES))
        self.DeclareStateOutputPort("fault_flags", self._flags)
        self._step = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)

    def _sample(self, context, discrete_state, advance: bool) -> None:
        k = int(context.get_discrete_state(self._step).GetAtIndex(0))
        values = {name: port.Eval(context)[None, :]
                  for name, port in zip(self._names, self._inputs)}
        rows = self._pattern.rows(np.array([k]), np.array([context.get_time()]))
        out, flags = apply_rows(values, rows, self._config)
        for name, group in zip(self._names, self._groups):
            discrete_state.set_value(group, out[name][0])
        discrete_state.set_value(self._flags, flags[0].astype(float))
        if advance:
            discrete_state.set_value(self._step, np.array([k + 1.0]))

    def _update(self, context, discrete_state) -> None:
        self._sample(context, discrete_state, advance=True)

    def _initialize(self, context, discrete_state) -> None:
        self._sample(context, discrete_state, advance=False)


def AddSensorFaultInjector(builder: DiagramBuilder, *, config: FaultConfig,
                           ports: dict[str, OutputPort], time_step: float,
                           sensor_config: SensorsConfig | None = None,
                           name: str = "sensor_faults") -> SensorFaultInjector:
    """Adds a :class:`SensorFaultInjector` named ``name`` fed by ``ports`` (channel name ->
    output port, e.g. ``SensorBus.ports``); returns it (its outputs carry the same names).
    ``sensor_config`` gives σ_a and the encoder resolution (default: ``SensorsConfig()``)."""
    injector = builder.AddNamedSystem(name, SensorFaultInjector(
        config=config, sensor_config=sensor_config or SensorsConfig(),
        widths={channel: port.size() for channel, port in ports.items()},
        time_step=time_step))
    for channel, port in ports.items():
        builder.Connect(port, injector.GetInputPort(channel))
    return injector
