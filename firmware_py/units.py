"""Every change of unit in the firmware, in one place, from the specs' scales (firmware_py/gen/).

SI (rad, rad/s, Hz) meets two kinds of wire unit here: the servo's registers (pulses, 0.229 rpm velocity
LSBs) and fishlink's integer fields (mrad, mrad/s, mHz, milli-units). The tail beats once per motor-1 turn, so
a beat frequency in Hz is a motor speed in rev/s: no 2 pi goes in and out on the way to the shaft.
"""

import math

from firmware_py.gen.dxl_consts import PULSES_PER_REV, SCALE_GOAL_VELOCITY, SCALE_PRESENT_VELOCITY

RAD_PER_PULSE = 2 * math.pi / PULSES_PER_REV
_RPM_PER_LSB = SCALE_GOAL_VELOCITY  # Goal Velocity and Present Velocity share the scale (0.229 rpm)
LSB_PER_RADPS = 60.0 / (2 * math.pi) / _RPM_PER_LSB
# Present Velocity to mHz of the beat in integers: lsb * 229 // 60 (0.229 rpm = 229/60 mrev/s)
_VEL_MHZ_NUM = int(SCALE_PRESENT_VELOCITY * 1000 + 0.5)
_VEL_MHZ_DEN = 60


def hz_to_velocity_lsb(freq_hz):
    """Goal Velocity (register units) that turns a motor once per beat at freq_hz."""
    return int(round(freq_hz * 60.0 / _RPM_PER_LSB))


def velocity_lsb_to_mhz(lsb):
    """Present Velocity as a beat frequency in mHz, in integers (no float on the hot path)."""
    return lsb * _VEL_MHZ_NUM // _VEL_MHZ_DEN


def pulses_to_rad(pulses):
    return pulses * RAD_PER_PULSE


# theta2 in the controller and the mode scheduler: Q8 units, 1/256 of a pulse (integers on the hot path)
Q8_PER_PULSE = 256
_HALF_TURN = PULSES_PER_REV // 2
# milliradians per pulse as a ratio of small integers: 2 pi 1000 / 4096 = 6283.185 / 4096
MRAD_PER_TURN = 6283
# Present Velocity to mrad/s: 0.229 rpm = 0.229 * 2 pi / 60 rad/s = 23.981 mrad/s per LSB
MRADPS_PER_LSB_NUM = int(SCALE_PRESENT_VELOCITY * 2 * math.pi / 60 * 1e6 + 0.5)  # / 1000


# the phase lock's gain: PHASE_KP (1/s) times a phase error in pulses, as Goal Velocity LSB, is
# KP * (2 pi / 4096) * (60 / (2 pi 0.229)) = KP_milli * 60 / (4096 * 229): 2 pi cancels, an exact ratio of integers
# (reduced, so that error * KP_milli * numerator stays below 2**30 for |error| <= 2048, KP <= 20)
def _reduced(num, den):
    a, b = num, den
    while b:
        a, b = b, a % b
    return num // a, den // a


PHASE_NUM, PHASE_DEN = _reduced(60, PULSES_PER_REV * int(SCALE_GOAL_VELOCITY * 1000 + 0.5))


def div_round_even(a, b):
    """a / b rounded half to even (as round() of the float), in integers (b > 0)."""
    q = a // b
    r2 = 2 * (a - q * b)
    if r2 > b or (r2 == b and q & 1):
        q += 1
    return q


def div_round(a, b):
    """a / b rounded half away from zero, in integers (b > 0)."""
    return (a + b // 2) // b if a >= 0 else -((b // 2 - a) // b)


def wrap_pulses(p):
    """A motor angle in pulses into [-2048, 2048): one turn, centred on 0."""
    return ((p + _HALF_TURN) % PULSES_PER_REV) - _HALF_TURN


def pulses_to_mrad(p):
    """Pulses (|p| up to a few turns) to milliradians, in integers."""
    return div_round(p * MRAD_PER_TURN, PULSES_PER_REV)


# 2 pi in microradians: a heading in mrad is wrapped at this precision (2 pi = 6283 mrad would drift 0.185 mrad
# for every turn the unwrapped yaw has made)
_URAD_PER_TURN = 6283185
_URAD_HALF_TURN = 3141593
_URAD_SHORT = _URAD_PER_TURN - 1000 * MRAD_PER_TURN  # what 6283 whole mrad miss of a turn, in urad (185)
# Q8 (1/256 pulse) per mrad, 1048576 / 6283.185 = 166.886053, as 183074 / 1097 (within 1e-8)
_Q8_PER_MRAD_NUM, _Q8_PER_MRAD_DEN = 183074, 1097


def wrap_mrad(x):
    """An angle in mrad (an unwrapped heading: any number of turns) into [-pi, pi) as mrad, in integers (the
    heading sample's path makes no float)."""
    turns = x // MRAD_PER_TURN
    r = (x - turns * MRAD_PER_TURN) * 1000 - turns * _URAD_SHORT  # x less (about) its whole turns, in urad
    return div_round((r + _URAD_HALF_TURN) % _URAD_PER_TURN - _URAD_HALF_TURN, 1000)


def urad_to_q8(u):
    """Microradians (|u| <= 4,000,000) to Q8 (1/256 pulse), rounded, in integers below 2**30: whole mrad and
    the rest apart."""
    m = u // 1000
    return div_round(m * _Q8_PER_MRAD_NUM + div_round((u - m * 1000) * _Q8_PER_MRAD_NUM, 1000), _Q8_PER_MRAD_DEN)


def q8_to_mrad(q):
    """A Q8 angle (1/256 pulse) to milliradians, in integers (16 bits of precision kept, below 2**30)."""
    return div_round((q >> 4) * MRAD_PER_TURN, PULSES_PER_REV * 16)


def rad_to_q8(angle_rad):
    return int(round(angle_rad / RAD_PER_PULSE * Q8_PER_PULSE))


def q8_to_rad(q):
    return q * RAD_PER_PULSE / Q8_PER_PULSE


def velocity_lsb_to_mradps(lsb):
    """Present Velocity in mrad/s of the shaft, in integers."""
    return div_round(lsb * MRADPS_PER_LSB_NUM, 1000)


def to_milli(x):
    """x * 1000 rounded half away from zero (as the host rounds): the unit of every fishlink `_milli`,
    `_mrad` and `_mhz` field."""
    v = x * 1000
    return int(v + 0.5) if v >= 0 else -int(-v + 0.5)


def from_milli(m):
    return m / 1000


def to_i16(v):
    """Saturate an integer to the i16 a fishlink field carries."""
    return -32768 if v < -32768 else 32767 if v > 32767 else v
