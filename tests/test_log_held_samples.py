"""The sample rows of a held channel inferred from its values (logs/held_samples.py): a
quantized IMU at rest repeats its samples, an IMU with its own clock is off the clock from
t = 0, an irregular channel is refused naming it."""

import numpy as np
import pytest

from drake_jointest.logs.format import Log, make_meta
from drake_jointest.logs.held_samples import (
    changed_rows,
    infer_sample_rows,
    rows_from_counter,
)
from drake_jointest.logs.imu_samples import (
    imu_rows_of_log,
    imu_sample_ticks,
    inferred_imu_clocks,
)
from drake_jointest.validation import DataError

H = 1e-3       # 1 kHz rows
RATE = 75.0


def held_imu(seed, *, T=4000, rate=RATE, phase=0.0047, lsb=0.05, noise=0.004):
    """A 3-axis sensor at ``rate`` (its own clock: first sample at ``phase``), quantized to
    ``lsb``, at rest for the first and last quarter and moving between, held on rows of H
    (sample s first shows on the first row strictly after s). Returns t, the held values and
    the true rows of each sample."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) * H
    instants = phase + np.arange(int((t[-1] - phase) * rate) + 1) / rate
    instants = instants[instants < t[-1]]
    moving = np.clip(np.sin(np.pi * (instants - t[-1] / 4) / (t[-1] / 2)), 0.0, None)
    moving[(instants < t[-1] / 4) | (instants > 3 * t[-1] / 4)] = 0.0
    clean = np.column_stack([moving, 0.5 * moving, 9.81 + 0.0 * moving])
    samples = lsb * np.round((clean + noise * rng.standard_normal(clean.shape)) / lsb)
    shows = np.searchsorted(t, instants, side="right")
    # row 0 holds the sample taken last before it (the sensor was running before the log)
    before = lsb * np.round(np.array([0.0, 0.0, 9.81]) / lsb)
    index = np.searchsorted(shows, np.arange(T), side="right") - 1
    values = np.where(index[:, None] >= 0, samples[np.maximum(index, 0)], before)
    return t, values, np.concatenate([[0], shows])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_quantized_sensor_at_rest_keeps_every_sample(seed):
    t, values, truth = held_imu(seed)
    seen = np.concatenate([[0], changed_rows(values)])
    # at rest the quantized sensor repeats itself: the changes alone drop samples
    assert seen.size < 0.8 * truth.size
    rows = infer_sample_rows(t, values, rate_hz=RATE, name="link_gyro")
    np.testing.assert_array_equal(rows, truth)


@pytest.mark.parametrize("off", [8e-5, -0.03])
def test_a_clock_off_its_nominal_rate_keeps_every_sample(off):
    # a crystal 80 ppm fast, an oscillator 3 % slow: every sample kept, the changes on their
    # rows; a repeat's row has no exact phase to follow (the rows near it move it): within one
    t, values, truth = held_imu(3, rate=RATE * (1 + off))
    rows = infer_sample_rows(t, values, rate_hz=RATE, name="x")
    assert rows.size == truth.size
    assert set(changed_rows(values)) <= set(rows.tolist())
    assert np.abs(rows - truth).max() <= 1


def test_a_constant_channel_is_a_clock_from_the_first_row():
    t = np.arange(100) * H
    rows = infer_sample_rows(t, np.ones((100, 2)), rate_hz=100.0, name="x")
    np.testing.assert_array_equal(rows, np.arange(0, 100, 10) + np.r_[0, np.ones(9, int)])


def test_irregular_channels_are_refused_naming_them():
    t, a, _ = held_imu(4, T=1000, noise=0.5)
    _, b, _ = held_imu(5, T=1000, phase=0.0061, noise=0.5)
    # two IMUs on their own clocks in one channel: changes a few ms apart
    with pytest.raises(DataError, match=r"link_gyro: its held values change every 6\.\d+ ms "
                                        r".*several clocks in one channel"):
        infer_sample_rows(t, np.hstack([a, b]), rate_hz=RATE, name="link_gyro")
    # one IMU whose samples show late now and then (jitter beyond a row and a quarter period)
    late = a.copy()
    shows = np.concatenate([[0], changed_rows(a)])
    for r in shows[5:40:7]:
        late[r:r + 5] = late[r - 1]
    with pytest.raises(DataError, match=r"link_gyro: a new value on row \d+, [\d.]+ ms after "
                                        r"the one on row \d+: not a whole number of nominal "
                                        r"periods .*irregular sampling"):
        infer_sample_rows(t, late, rate_hz=RATE, name="link_gyro")
    # another rate than the nominal one
    t, c, _ = held_imu(6, T=2000, rate=80.0, noise=0.5)
    with pytest.raises(DataError, match=r"link_accel: its held values change every 12\.\d* ms "
                                        r"\(\d+\.?\d* Hz\), the nominal rate is 75 Hz: off by "
                                        r"more than 5 %"):
        infer_sample_rows(t, c, rate_hz=RATE, name="link_accel")
    with pytest.raises(DataError, match=r"ee_accel: its nominal period 1\.221 ms is under 4 rows"):
        infer_sample_rows(t, c, rate_hz=819.2, name="ee_accel")


def test_the_estimator_takes_an_own_clock_where_its_values_show():
    # a log declaring the IMU's rate (a clock from t = 0) whose IMU runs on its own clock:
    # the rows where the values change win, and it is said
    t, values, truth = held_imu(7)
    log = Log(t=t, channels={"link_gyro": values[:, :1], "link_accel": values},
              meta=make_meta(rates={"link_gyro": RATE}))
    assert not np.array_equal(log.sample_rows("link_gyro"), truth)
    said = []
    rows, ticks = imu_sample_ticks(log, "link_gyro", also=("link_accel",), say=said.append)
    np.testing.assert_array_equal(rows, truth)
    np.testing.assert_array_equal(ticks, truth)
    assert len(said) == 1 and said[0].startswith("link_gyro: its held values change on rows "
                                                 "that a clock from t = 0")
    # no declared rate (a CSV import): the nominal rate of the IMUs, silently
    log.meta["rates"] = {}
    said.clear()
    rows, _ = imu_sample_ticks(log, "link_gyro", rate_hz=RATE, also=("link_accel",),
                               say=said.append)
    np.testing.assert_array_equal(rows, truth)
    assert said == []
    # recorded rows win over everything
    log.meta["sample_rows"] = {"link_gyro": [0, 7, 20]}
    assert imu_sample_ticks(log, "link_gyro", rate_hz=RATE)[0].tolist() == [0, 7, 20]


def two_imus(a, b, t):
    """A log of two 3-axis IMUs (gyro: the first axis) of held values ``a``, ``b`` on ``t``,
    recording no rows and no rates (a CSV export without sample columns)."""
    return Log(t=t, channels={"link_gyro": np.hstack([a[:, :1], b[:, :1]]),
                              "link_accel": np.hstack([a, b])}, meta=make_meta())


def test_imus_sharing_a_clock_off_its_rate_keep_one_set_of_rows():
    # one clock 3 % slow, two quantized IMUs at rest: each IMU's own rows place some of its
    # repeats a row off the other's (a repeat off the nominal rate is known to within a row),
    # but one clock gives every change of both: the rows inferred together, as before
    t, a, truth = held_imu(10, rate=RATE * 0.97)
    _, b, _ = held_imu(20, rate=RATE * 0.97)
    log = two_imus(a, b, t)
    assert inferred_imu_clocks(log, num_imus=2, rate_hz=RATE) is not None
    same, one_clock = imu_rows_of_log(log, num_imus=2, rate_hz=RATE)
    assert same is log and one_clock is not None
    rows, ticks = imu_sample_ticks(log, "link_gyro", rate_hz=RATE, also=("link_accel",))
    np.testing.assert_array_equal(one_clock[0], rows)
    np.testing.assert_array_equal(one_clock[1], ticks)


def test_imus_on_their_own_clocks_get_their_own_rows():
    # two IMUs at 75 Hz on clocks 1.4 ms apart: no one clock gives both (refused together),
    # each IMU's own columns give its rows exactly, recorded on the log per IMU and said
    t, a, truth_a = held_imu(4, phase=0.0047)
    _, b, truth_b = held_imu(5, phase=0.0061)
    log = two_imus(a, b, t)
    with pytest.raises(DataError, match=r"^link_gyro: .*several clocks in one channel"):
        imu_sample_ticks(log, "link_gyro", rate_hz=RATE, also=("link_accel",))
    said = []
    own, one_clock = imu_rows_of_log(log, num_imus=2, rate_hz=RATE, say=said.append)
    assert one_clock is None and own.has_separate_clocks("link_gyro")
    for j, truth in enumerate((truth_a, truth_b)):
        np.testing.assert_array_equal(own.sensor_sample_rows("link_gyro", sensors=2)[j], truth)
        np.testing.assert_array_equal(own.sensor_sample_rows("link_accel", sensors=2)[j], truth)
    assert len(said) == 1 and said[0].startswith("link_gyro / link_accel: no one clock gives")
    # IMU 1 alone irregular (its samples show 5 rows late now and then): refused naming it
    late = b.copy()
    shows = np.concatenate([[0], changed_rows(b)])
    for r in shows[5:40:7]:
        late[r:r + 5] = late[r - 1]
    with pytest.raises(DataError, match=r"^link_gyro / link_accel: IMU 1: its held values "
                                        r"change every [\d.]+ ms .*off by more than 5 %"):
        imu_rows_of_log(two_imus(a, late, t), num_imus=2, rate_hz=RATE)


def test_a_16_bit_sequence_counter_wrapping_twice_gives_the_unwrapped_rows():
    # an IMU board's 16-bit sequence number over 140 000 samples (it wraps 65535 -> 0 twice),
    # each held 1-3 rows, 1 % of the samples lost (the counter skips them, at a wrap too)
    rng = np.random.default_rng(11)
    seq = np.arange(140_000)
    seq = seq[(rng.random(seq.size) > 0.01) | (seq % 65536 == 0)]
    seq = np.delete(seq, np.flatnonzero(seq == 65536))          # the first wrap skips 0
    held = np.repeat(seq, rng.integers(1, 4, size=seq.size))
    wrapped = held % 65536
    assert np.count_nonzero(np.diff(wrapped) < 0) == 2
    truth = rows_from_counter(held, name="imu")
    assert truth.size == seq.size
    np.testing.assert_array_equal(rows_from_counter(wrapped, name="imu", wrap=65536.0), truth)
    # without the modulus: the first wrap is refused, naming its row and the key
    first = int(np.flatnonzero(np.diff(wrapped) < 0)[0]) + 1
    with pytest.raises(DataError, match=rf"^imu: row {first}: the sample counter goes back "
                                        rf"\(65535\.0 -> 1\.0\).*declare its modulus, "
                                        rf"link_imus\.sample_wrap"):
        rows_from_counter(wrapped, name="imu", wrap_key="link_imus.sample_wrap")
    # an 8-bit counter read at a 16-bit modulus: its wrap is a decrease no wrap explains
    with pytest.raises(DataError, match=r"^imu: row \d+: the sample counter jumps \(255\.0 -> "
                                        r"0\.0\), which a wrap at 65536 does not explain"):
        rows_from_counter(np.repeat(np.arange(600) % 256, 2), name="imu", wrap=65536.0)
