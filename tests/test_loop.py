"""The simulated drives' velocity loop (hopper_fw/canbus/loop.py) against the closed
forms of its own equations."""

import math

import pytest

from hopper_fw.canbus.loop import LoopSettings, VelocityLoop
from hopper_fw.errors import InputError

DT = 1e-3


def _run(loop, commands, dt=DT):
    for v in commands:
        loop.step(v, dt)
    return loop


def test_the_default_is_ideal_tracking():
    loop = _run(VelocityLoop(LoopSettings()), [3.0, -1.0, 2.5])
    assert LoopSettings().ideal and loop.v == 2.5
    assert loop.x == pytest.approx((3.0 - 1.0 + 2.5) * DT, abs=1e-15)


def test_a_first_order_loop_follows_a_step_as_its_exponential():
    f = 20.0
    w = 2 * math.pi * f
    loop = VelocityLoop(LoopSettings(bandwidth_hz=f))
    for k in range(1, 101):
        loop.step(1.0, DT)
        t = k * DT
        assert loop.v == pytest.approx(1.0 - math.exp(-w * t), rel=1e-12)
        assert loop.x == pytest.approx(t - (1.0 - math.exp(-w * t)) / w, rel=1e-12)
    lag = 100 * DT - loop.x  # the position lags the commands' integral by about 1 / w
    assert lag == pytest.approx(1.0 / w, rel=1e-3)


def test_a_first_order_loop_keeps_the_commands_integral_once_settled():
    """Its DC gain is 1 and it never overshoots: after the stream, the motor's travel
    is the commands' integral, and while it moves it is behind."""
    loop = VelocityLoop(LoopSettings(bandwidth_hz=20.0))
    commands = [math.sin(math.pi * k / 300) for k in range(301)] + [0.0] * 2000
    travel = sum(commands) * DT
    behind = []
    for k, v in enumerate(commands):
        loop.step(v, DT)
        behind.append(sum(commands[: k + 1]) * DT - loop.x)
    assert max(behind[1:300]) > 0.005 and min(behind[1:300]) > 0
    assert loop.x == pytest.approx(travel, rel=1e-9)


def test_saturation_ramps_at_max_accel_then_the_exponential():
    f, amax = 20.0, 50.0
    w = 2 * math.pi * f
    loop = VelocityLoop(LoopSettings(bandwidth_hz=f, max_accel=amax))
    loop.step(10.0, DT)  # w * 10 = 1257 > 50: saturated the whole tick
    assert loop.v == pytest.approx(amax * DT) and loop.x == pytest.approx(amax * DT**2 / 2)
    t_sat = (10.0 - amax / w) / amax  # until w |e| = amax
    ramp = VelocityLoop(LoopSettings(bandwidth_hz=f, max_accel=amax))
    _run(ramp, [10.0] * math.ceil(t_sat / DT + 1))
    assert ramp.v < 10.0 and ramp.v > amax * t_sat  # past the ramp: the exponential
    only = _run(VelocityLoop(LoopSettings(max_accel=amax)), [1.0] * 30)  # no loop: a ramp
    assert only.v == 1.0 and only.x == pytest.approx(30 * DT - 1.0 / (2 * amax))


def test_a_pi_loop_overshoots_and_settles_without_error():
    loop = VelocityLoop(LoopSettings(bandwidth_hz=20.0, kind="pi"))
    vs = []
    for _ in range(500):
        loop.step(1.0, DT)
        vs.append(loop.v)
    assert max(vs) > 1.05  # the PI's zero
    assert vs[-1] == pytest.approx(1.0, abs=1e-6)
    # behind while it rises; its integrator then makes the lag up: no position error left
    assert 500 * DT - loop.x == pytest.approx(0.0, abs=1e-6)
    rising = _run(VelocityLoop(LoopSettings(bandwidth_hz=20.0, kind="pi")), [1.0] * 10)
    assert 10 * DT - rising.x > 0.001


def test_a_pi_loop_s_acceleration_saturates_and_its_integrator_holds():
    """Saturated, the loop accelerates at max_accel and its integrator does not wind up:
    it still settles on the command, with no larger overshoot than the free loop's."""
    settings = LoopSettings(bandwidth_hz=20.0, max_accel=100.0, kind="pi")
    first = _run(VelocityLoop(settings), [5.0])
    assert first.v == pytest.approx(100.0 * DT)  # the first tick: at max_accel, no more
    held, free = VelocityLoop(settings), VelocityLoop(LoopSettings(bandwidth_hz=20.0, kind="pi"))
    peaks = {"held": 0.0, "free": 0.0}
    for _ in range(1000):
        held.step(5.0, DT)
        free.step(5.0, DT)
        peaks["held"], peaks["free"] = max(peaks["held"], held.v), max(peaks["free"], free.v)
    assert held.v == pytest.approx(5.0, abs=1e-3) and free.v == pytest.approx(5.0, abs=1e-6)
    assert peaks["held"] <= peaks["free"]


def test_the_encoder_reports_whole_counts():
    loop = VelocityLoop(LoopSettings(bandwidth_hz=50.0, encoder_counts=4096))
    _run(loop, [0.37] * 123)
    assert loop.reported() * 4096 == round(loop.x * 4096)
    assert abs(loop.reported() - loop.x) <= 0.5 / 4096


@pytest.mark.parametrize(
    "kw, words",
    [
        ({"bandwidth_hz": 0.0}, "loop_bandwidth"),
        ({"bandwidth_hz": float("nan")}, "loop_bandwidth"),
        ({"max_accel": -1.0}, "max_accel"),
        ({"encoder_counts": 0}, "encoder_counts"),
        ({"kind": "pid"}, "first-order, pi"),
    ],
)
def test_loop_settings_are_checked(kw, words):
    with pytest.raises(InputError, match=words):
        LoopSettings(**kw)


# --- the simulated drives with a loop, on python-can's virtual bus ------------------------


def _zoh_positions(commands, rate_hz, w):
    """The position after each tick of a first-order velocity loop of pole ``w`` (1/s)
    fed ``commands`` held one tick each: the exact zero-order-hold discretisation of
    dx/dt = v, dv/dt = w (u - v), by scipy's matrix exponential (independent of
    hopper_fw's loop)."""
    import numpy as np
    from scipy.signal import cont2discrete

    a = np.array([[0.0, 1.0], [0.0, -w]])
    b = np.array([[0.0], [w]])
    ad, bd, *_ = cont2discrete((a, b, np.eye(2), np.zeros((2, 1))), 1.0 / rate_hz, method="zoh")
    state, out = np.zeros(2), []
    for u in commands:
        state = ad @ state + bd[:, 0] * u
        out.append(state[0])
    return np.array(out)


def test_a_lagging_hopper_driver_reports_what_its_loop_did(short_build):
    """A 20 Hz loop: every position report during the stream is the loop's position
    (scipy's exact discretisation), behind the commands' integral by about v / w."""
    from hopper_fw.canbus import BusConfig, Streamer, StreamOptions
    from hopper_fw.canbus import protocol as p

    from .test_canbus import Rig

    f = 20.0
    rig = Rig(short_build, "hopper", driver={"loop": LoopSettings(bandwidth_hz=f)})
    Streamer(rig.bus, short_build, BusConfig(), StreamOptions(late_abort=5.0)).run()
    rig.close()
    table = short_build.axes["psi"].table.astype(float)
    model = _zoh_positions(table, short_build.rate_hz, 2 * math.pi * f) * short_build.rate_hz
    ideal = table.cumsum()
    reports = [p.decode_position(m) for m in rig.frames if m.arbitration_id == 0x181]
    assert len(reports) >= 9  # every 100 setpoints, and at the end
    lags = []
    for value, tick in reports:
        assert abs(value - model[tick]) <= 1.0, (tick, value, model[tick])  # whole LSB ticks
        lags.append(ideal[tick] - value)
    print(f"20 Hz loop: lag at the reports {[round(x) for x in lags]} LSB ticks")
    final_value, final_tick = reports[-1]
    assert final_tick == short_build.ticks
    assert final_value == rig.results[1]["position"] == round(model[-1])
    assert abs(ideal[-1] - final_value) > 1000  # the lag, in LSB ticks: ideal tracking has 0


@pytest.mark.parametrize("protocol", ["odrive", "cia402"])
def test_lagging_odrive_and_cia402_drives_report_the_loop_in_encoder_counts(short_build, protocol):
    """A 20 Hz loop and a 2048-count encoder: each periodic position report (ODrive's
    encoder estimate every 100 setpoints, CiA 402's position actual every 10 SYNCs) is the
    loop's position (scipy's discretisation) in whole counts."""
    import struct

    import numpy as np

    from hopper_fw.canbus import BusConfig, Streamer, StreamOptions
    from hopper_fw.canbus import cia402 as c
    from hopper_fw.canbus import protocol as p

    from .test_canbus import Rig

    f, counts = 20.0, 2048
    cfg = BusConfig(protocol=protocol)
    loop = LoopSettings(bandwidth_hz=f, encoder_counts=counts)
    rig = Rig(short_build, protocol, driver={"loop": loop})
    Streamer(rig.bus, short_build, cfg, StreamOptions(late_abort=5.0)).run()
    rig.close()
    m, ax = short_build.axes["psi"], cfg.axis("psi")
    w = 2 * math.pi * f
    if protocol == "odrive":
        scale = p.motor_rev_per_s("psi", m.lsb, ax.gear_ratio, ax.lead)
        model = _zoh_positions(m.table * scale, short_build.rate_hz, w)  # rev
        frames = [x for x in rig.frames if x.arbitration_id == p.odrive_id(1, 0x09)]
        got = [struct.unpack("<ff", bytes(x.data))[0] for x in frames][: m.table.size // 100]
        want = [np.round(model[100 * (j + 1) - 1] * counts) / counts for j in range(len(got))]
        quantum = 1.0 / counts
    else:
        units = c.drive_velocities(m.table, m.lsb, c.units_per_si("psi", ax))  # inc/s
        model = _zoh_positions(units.astype(float), short_build.rate_hz, w)  # increments
        frames = [x for x in rig.frames if x.arbitration_id == 0x181]
        got = [int.from_bytes(bytes(x.data[2:6]), "little", signed=True) for x in frames]
        quantum = ax.increments_per_rev / counts
        # TPDO1 goes out at every 10th SYNC: SYNC k applies tick k - 1's RPDO
        want = [np.round(model[10 * (j + 1) - 1] / quantum) * quantum for j in range(len(got))]
        got, want = got[: m.table.size // 10], want[: m.table.size // 10]
    assert len(got) >= 9
    assert np.allclose(got, want, rtol=2**-22, atol=quantum * 1.001), (got[:5], want[:5])
    every = 100 if protocol == "odrive" else 10
    commands = m.table * scale if protocol == "odrive" else units.astype(float)
    ideal = np.cumsum(commands) / short_build.rate_hz  # where ideal tracking would be
    ahead = [ideal[every * (j + 1) - 1] - g for j, g in enumerate(got)]
    assert max(map(abs, ahead)) > 10 * quantum  # the lag, shown in the reports


@pytest.mark.parametrize(
    "args, words",
    [
        (["--encoder-counts", "4096"], "--encoder-counts: the hopper driver reports whole LSB"),
        (["--loop", "pi"], "--loop: only with --loop-bandwidth"),
        (["--loop-bandwidth", "0"], "--loop-bandwidth: expected a finite number > 0, got '0'"),
        (["--max-accel", "nan"], "--max-accel: expected a finite number > 0, got 'nan'"),
        (["--protocol", "odrive", "--encoder-counts", "0"], "--encoder-counts: expected"),
    ],
)
def test_bad_loop_options_are_one_line_and_exit_2(capsys, args, words):
    from hopper_fw.cli import main

    assert main(["sim-driver", "--node", "1", "-i", "virtual", "-c", "loop", *args]) == 2
    err = capsys.readouterr().err
    assert words in err and err.count("\n") == 1, err
