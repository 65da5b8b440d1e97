"""Units and limits come from the specs, each defined once: the field names agree with their units, the two
sides convert alike, and the SDK, the CLI and the firmware enforce one frequency limit and one theta2 limit."""

from __future__ import annotations

import copy
import math
import subprocess
import sys

import pytest

import protocol
from firmware_py import params as firmware_params
from firmware_py import units as fw_units
from firmware_py.gen import fishlink_msgs
from host_sdk.cli import base
from protocol import units

SPEC = protocol.fishlink_spec()


def test_every_field_name_says_its_unit():
    """A `_mrad` field is in mrad, and every field in a physical unit carries that unit's suffix."""
    suffix_of = {unit: suffix for suffix, unit in units.SUFFIXES.items()}
    for message in SPEC["messages"]:
        for f in message["field_list"]:
            name, unit = f["name"], f["unit"]
            for suffix, expected in units.SUFFIXES.items():
                if name.endswith(suffix) and not any(name.endswith(s) for s in units.SUFFIXES if len(s) > len(suffix)):
                    assert unit == expected, f"{message['name']}.{name} is in {unit!r}, its name says {expected}"
            if unit in units.UNITS:
                assert name.endswith(suffix_of[unit]), f"{message['name']}.{name} ({unit}) lacks {suffix_of[unit]}"


def test_the_unit_check_can_fail(monkeypatch):
    bad = copy.deepcopy(SPEC["messages"])  # a shallow copy would change the cached spec for every later test
    assert any(f["unit"] == "mrad" for m in bad for f in m["field_list"])
    for m in bad:
        for f in m["field_list"]:
            if f["name"] == "theta1_mrad":
                f["unit"] = "mrad/s"  # a mismatch the test above must catch
    monkeypatch.setitem(SPEC, "messages", bad)
    with pytest.raises(AssertionError, match="theta1_mrad"):
        test_every_field_name_says_its_unit()


@pytest.mark.parametrize("message,field,si,wire", [
    ("COMMAND", "freq_mhz", 1.25, 1250),
    ("COMMAND", "target_mrad", -1.71, -1710),
    ("TELEMETRY", "omega1_mradps", 6.2832, 6283),
    ("TELEMETRY", "voltage_mv", 11.87, 11870),
    ("TELEMETRY", "load1_permille", 0.575, 575),
])
def test_host_conversions_both_ways(message, field, si, wire):
    assert units.to_wire(message, field, si) == wire
    assert units.to_si(message, field, wire) == pytest.approx(si, abs=5e-4)


@pytest.mark.parametrize("value,why", [(math.nan, "not a finite number"), (70.0, "out of the field's range"),
                                       ("1", "not a number")])
def test_a_bad_value_names_its_field(value, why):
    with pytest.raises(ValueError, match=f"COMMAND.freq_mhz: .*{why}"):
        units.to_wire("COMMAND", "freq_mhz", value)


@pytest.mark.parametrize("freq_hz", [0.25, 1.0, 1.26, 1.7])
def test_firmware_and_host_turn_a_frequency_into_the_same_servo_goal(freq_hz):
    assert fw_units.hz_to_velocity_lsb(freq_hz) == units.velocity_lsb(freq_hz)
    lsb = units.velocity_lsb(freq_hz)
    assert fw_units.velocity_lsb_to_mhz(lsb) == pytest.approx(1000 * freq_hz, abs=4)  # one LSB is 3.8 mHz
    assert fw_units.velocity_lsb_to_mradps(lsb) == pytest.approx(1000 * units.register_to_si("PRESENT_VELOCITY", lsb),
                                                                abs=0.55)  # rounded
    assert fw_units.pulses_to_rad(1024) == pytest.approx(units.register_to_si("PRESENT_POSITION", 1024)) == \
        pytest.approx(math.pi / 2)


def test_one_frequency_limit_and_one_theta2_limit_everywhere():
    freq, theta2 = units.LIMITS["freq_hz"], units.LIMITS["theta2_rad"]
    # the firmware's parameters cannot exceed them, and are generated from the same numbers
    table = {row[0]: row for row in firmware_params.TABLE}
    assert table["FREQ_MAX"][4] == freq["max"] == fishlink_msgs.FREQ_HZ_MAX
    assert table["THETA2_MAX"][4] == theta2["max"] == fishlink_msgs.THETA2_RAD_MAX == table["HDG_I_MAX"][4]
    # the CLI's options are those ranges
    assert (base.FREQ_HZ.min, base.FREQ_HZ.max, base.FREQ_HZ.min_open) == (0.0, freq["max"], True)
    assert base.THETA2_DEG.max == pytest.approx(math.degrees(theta2["max"]), abs=1e-3)
    # the SDK refuses beyond them, at the resolution they travel in
    assert units.check_limit("theta2_rad", -1.571) == -1.571  # -1571 mrad: the limit itself
    with pytest.raises(ValueError, match=r"freq_hz: 1.8 is not in \(0, 1.7\]"):
        units.check_limit("freq_hz", 1.8)
    with pytest.raises(ValueError, match="theta2_rad"):
        units.check_limit("theta2_rad", 1.6)


def test_the_cli_refuses_a_frequency_beyond_the_spec_in_one_line():
    code = "import sys; from host_sdk.cli import main; sys.exit(main())"
    proc = subprocess.run([sys.executable, "-c", code, "swim", "--port", "sim://", "--freq-hz", "1.8"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "1.8" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_the_firmwares_integer_conversions_equal_the_float_ones():
    """The cycle converts in integers (no float per cycle); each agrees with the float formula it replaces."""
    for p in range(-3 * 4096, 3 * 4096, 7):
        w = fw_units.wrap_pulses(p)
        assert -2048 <= w < 2048 and (w - p) % 4096 == 0
        want = fw_units.to_milli(fw_units.pulses_to_rad(w))
        assert abs(fw_units.pulses_to_mrad(w) - want) <= 1
    for q in range(-2048 * 256, 2048 * 256, 977):
        assert abs(fw_units.q8_to_mrad(q) - fw_units.to_milli(fw_units.q8_to_rad(q))) <= 1
    for lsb in range(-1023, 1024, 3):
        want = fw_units.to_milli(units.register_to_si("PRESENT_VELOCITY", lsb))
        assert abs(fw_units.velocity_lsb_to_mradps(lsb) - want) <= 1
    for a in range(-50, 51):
        assert fw_units.div_round(a, 10) == (int(a / 10 + 0.5) if a >= 0 else -int(-a / 10 + 0.5))
    assert fw_units.rad_to_q8(fw_units.q8_to_rad(12345)) == 12345


def test_the_heading_samples_integer_wrap_and_theta2_conversion_follow_the_float_ones():
    """The heading sample's path is integer (it allocates nothing): an unwrapped heading in mrad wraps as the float
    wrap of it does, over three turns either way exactly and over hundreds within the last mrad's rounding (a
    2 pi of 6283 whole mrad would be 0.185 mrad short per turn); urad to Q8 is the float conversion within one Q8."""
    import math

    def float_wrap(mrad):
        return fw_units.to_milli((mrad / 1000 + math.pi) % (2 * math.pi) - math.pi)

    for m in range(-20000, 20001):
        assert fw_units.wrap_mrad(m) == float_wrap(m)
    for m in range(-2_000_000, 2_000_001, 997):  # ~320 turns either way
        w = fw_units.wrap_mrad(m)
        assert -3142 <= w <= 3142 and abs(w - float_wrap(m)) <= 1
    off = [abs(fw_units.urad_to_q8(u) - fw_units.rad_to_q8(u / 1e6)) for u in range(-4_000_000, 4_000_001, 997)]
    assert max(off) <= 1 and sum(off) < 20


def test_the_phase_lock_in_integers_follows_the_float_law():
    """Symmetric mode's motor-2 goal: goal1 + round(PHASE_KP * phase error), in integers, exactly what the float
    law gives (an exact ratio: a rounding differing in a few cases moved a fit of the closed loop elsewhere)."""
    from firmware_py.modes import MODE_SYMMETRIC, ModeScheduler
    from firmware_py.params import ParamTable

    class Master:
        pos = [0, 2048]
        mode = [1, 1]
        clock = None  # the heading sampler's (not used here)

    p = ParamTable()
    sch = ModeScheduler(Master(), p)
    sch.mode = MODE_SYMMETRIC
    sch._set_freq(1.0)
    for kp in (0.0, 3.0, 12.0, 12.345, 20.0):
        p.set("PHASE_KP", kp)
        for err in range(-2047, 2048, 13):
            Master.pos[0] = 4096 * 3 + err  # motor 1 three turns on, err pulses ahead of motor 2
            sch.drive(0.01)
            law = sch.goal1 + round(kp * fw_units.pulses_to_rad(err) * fw_units.LSB_PER_RADPS)
            law = max(-460, min(460, law))
            assert sch.goal2 == law, (kp, err)
            assert sch.phase_error_pulses == err


def test_the_p_laws_integers_stay_below_2_30_whatever_the_gain_and_error(monkeypatch):
    """On a 32-bit board an integer of 2**30 or more is a long int on the heap: the P law limits theta2 in mrad
    before its Q8 product (KP up to 20, errors up to pi), and its result is the float law's within one Q8."""
    from firmware_py import control
    from firmware_py.params import ParamTable

    seen = []
    real = control.urad_to_q8
    monkeypatch.setattr(control, "urad_to_q8", lambda u: seen.append(u) or real(u))

    class Clock:
        def ticks_diff(self, a, b):
            return a - b

    for kp in (0.5, 2.0, 20.0):
        params = ParamTable(None)
        params.set("HDG_KP", kp)
        c = control.HeadingController(params)
        for error_mrad in range(-3141, 3142, 13):
            q8 = c.on_sample(error_mrad, 0, 0, Clock())
            lim = params.get("THETA2_MAX")
            want = fw_units.rad_to_q8(max(-lim, min(lim, kp * error_mrad / 1000)))
            assert abs(q8 - want) <= 1
    top = max(abs(u) for u in seen)
    assert top == 1571 * 1000 + 1000 and (top // 1000) * 183074 + 1000 * 183074 < 2**30  # its largest products
