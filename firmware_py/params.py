"""The parameter table: one place for every tunable (name, type, default, min, max, unit, and what it does),
bounds enforced on set, saved to the board's filesystem and reloaded at boot.

Values travel in milli-units (PARAM_SET.value_milli): `set_milli` checks the bounds at that resolution (so
THETA2_MAX = 1.5708 rad, sent as 1571, is its own maximum) and stores the value clamped into the SI bounds.
Every parameter acts at once when set. A params file that cannot be read is reported (`load_errors`), moved
aside to `<file>.bad` by the storage and never overwritten; entries out of range keep their default and are
reported too.
"""

from firmware_py.gen.fishlink_msgs import FREQ_HZ_MAX, THETA2_RAD_MAX
from firmware_py.units import from_milli, to_milli

VALUE_LIMIT = 1000000  # no parameter's bound is beyond this: a value past it is out of range before any conversion

# name, type ("i" integer, "f" float, "b" bool 0/1), default, min, max, unit; what each does is the comment (a
# description string per row would be heap on the board)
TABLE = (
    ("LOOP_HZ", "i", 100, 10, 400, "Hz"),  # control loop rate
    ("TELEM_HZ", "i", 10, 0, 100, "Hz"),  # telemetry rate (0 = off)
    ("HDG_KP", "f", 2.0, 0.0, 20.0, "rad/rad"),  # heading control proportional gain
    ("HDG_KI", "f", 0.0, 0.0, 5.0, "1/s"),  # heading control integral gain (0 = P only, as in the paper)
    ("HDG_I_MAX", "f", 0.8, 0.0, THETA2_RAD_MAX, "rad"),  # largest theta2 the integral term may contribute
    ("HDG_SLEW", "f", 3.0, 0.1, 20.0, "rad/s"),  # slew limit of the theta2 command
    ("THETA2_MAX", "f", THETA2_RAD_MAX, 0.1, THETA2_RAD_MAX, "rad"),  # theta2 saturation
    ("HDG_SOURCE", "i", 0, 0, 1, ""),  # heading used: 0 sample at theta1 = 0 (paper), 1 revolution average
    ("COAST_S", "f", 20.0, 0.0, 60.0, "s"),  # after STOP: time the tail steers the coast to the heading swum (0 off)
    ("COAST_KP", "f", 4.6, 0.0, 20.0, "rad/rad"),  # coast steering: crank angle off straight per rad of heading error
    ("COAST_MAX", "f", 0.6, 0.0, 1.5, "rad"),  # coast steering: largest crank angle off straight
    ("PARK_TORQUE", "b", 1, 0, 1, ""),  # the tail parked straight: 1 torque held, 0 released
    ("PHASE_KP", "f", 12.0, 0.0, 20.0, "1/s"),  # symmetric mode: motor-2 speed correction per rad of phase error
    ("FREQ_MAX", "f", 1.0, 0.1, FREQ_HZ_MAX, "Hz"),  # highest accepted beat (two XC430s follow 1.0 Hz under load)
    ("FS_LINK_MS", "i", 3000, 2000, 60000, "ms"),  # host-link silence (swimming) before the failsafe (> 1 Hz HEARTBEAT)
    ("FS_SERVO_MISS", "i", 25, 1, 1000, ""),  # consecutive failed servo reads before the failsafe (> a reboot)
    ("FS_IMU_MS", "i", 500, 50, 10000, "ms"),  # IMU silence before the failsafe
    ("FS_BATT_MV", "i", 10500, 6000, 12600, "mV"),  # battery voltage below which the low-battery timer runs
    ("FS_BATT_MS", "i", 2000, 0, 60000, "ms"),  # time below FS_BATT_MV before the failsafe
    ("FS_STALL_MS", "i", 300, 100, 5000, "ms"),  # a motor not following its goal this long has stopped obeying
    ("IMU_FREEZE_MS", "i", 300, 50, 5000, "ms"),  # identical IMU output this long while the tail beats: frozen
    ("IMU_DIST_MRAD", "i", 300, 50, 3142, "mrad"),  # magnetic heading vs integrated gyro beyond this: disturbed
    ("DXL_TIMEOUT_US", "i", 3000, 1000, 50000, "us"),  # servo reply timeout (1 Mbit/s: the state read's wire ~0.8 ms)
    ("DXL_RETRIES", "i", 1, 0, 5, ""),  # retries of a failed servo read within a cycle
    ("IMU_TIMEOUT_US", "i", 5000, 500, 50000, "us"),  # IMU reply timeout
)

INT, FLOAT, BOOL = 1, 2, 3  # fishlink PARAM_TYPE
_TYPES = {"i": INT, "f": FLOAT, "b": BOOL}


class ParamTable:
    def __init__(self, storage=None):
        self.storage = storage
        self.index = {}
        self.values = []
        for k, row in enumerate(TABLE):
            self.index[row[0]] = k
            self.values.append(row[2])
        self.version = 0  # counts every change of a value: parts that keep derived integers recompute on it
        self.loaded = False
        self.load_errors = []  # one line each: what was wrong with the params file
        self.on_change = None  # called with no arguments after any value changed
        if storage is not None:
            self._load()

    def _load(self):
        saved, errors = self.storage.load()
        if errors is not None:
            self.load_errors.extend(errors)
            return
        if saved is None:
            return
        name = self.storage.describe()
        if not isinstance(saved, dict):
            kept = self.storage.set_aside()
            self.load_errors.append(name + ": not a JSON object")
            self.load_errors.append(name + ": defaults used" + (", kept as .bad" if kept else ""))
            return
        for key in saved:
            try:
                value = saved[key]
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise ValueError(key + ": not a number")
                self.set(key, value)
            except (ValueError, TypeError, OverflowError) as exc:
                self.load_errors.append(name + ": " + str(exc) + ": default")
        self.loaded = True

    def __len__(self):
        return len(TABLE)

    def get(self, name):
        return self.values[self.index[name]]

    def find(self, name):
        """Index of a parameter, or -1."""
        return self.index.get(name, -1)

    def bounds_milli(self, k):
        """(lo, hi) of parameter k in the milli-units it travels in."""
        row = TABLE[k]
        return to_milli(row[3]), to_milli(row[4])

    def set_milli(self, k, milli):
        """Set parameter k from a value in milli-units, the bounds checked at that resolution; returns the
        value stored (clamped into the SI bounds). ValueError naming the parameter if out of range."""
        name, kind, _, lo, hi, _ = TABLE[k]
        lo_m, hi_m = self.bounds_milli(k)
        if milli < lo_m or milli > hi_m:
            raise ValueError(name + " outside [" + str(lo) + ", " + str(hi) + "]")
        if kind == "f":
            value = from_milli(milli)
            value = lo if value < lo else hi if value > hi else value
        else:
            if milli % 1000:
                raise ValueError(name + " must be an integer")
            value = milli // 1000
        self.values[k] = value
        self.version = (self.version + 1) & 0x3FFFFFFF
        if self.on_change is not None:
            self.on_change()
        return value

    def set(self, name, value):
        """Set in SI units; ValueError (naming it) if unknown, not finite or out of range. Returns the value
        stored."""
        k = self.index.get(name, -1)
        if k < 0:
            raise ValueError(name + " unknown")
        if value != value or value in (float("inf"), float("-inf")):
            raise ValueError(name + " not a finite number")
        row = TABLE[k]
        if not -VALUE_LIMIT <= value <= VALUE_LIMIT:  # before to_milli: 1e306 overflows its int()
            raise ValueError(name + " outside [" + str(row[3]) + ", " + str(row[4]) + "]")
        return self.set_milli(k, to_milli(value))

    def save(self):
        if self.storage is None:
            raise OSError("no storage")
        out = {}
        for k, row in enumerate(TABLE):
            out[row[0]] = self.values[k]
        self.storage.save(out)

    def reload(self):
        """Back to the saved values (defaults where none is saved); errors as at boot."""
        self.reset()
        self.load_errors = []
        if self.storage is not None:
            self._load()
        if self.on_change is not None:
            self.on_change()

    def reset(self):
        for k, row in enumerate(TABLE):
            self.values[k] = row[2]
        self.version = (self.version + 1) & 0x3FFFFFFF
        if self.on_change is not None:
            self.on_change()

    def describe(self, k):
        """(name, fishlink type, value, min, max, default, unit) of parameter k."""
        name, kind, default, lo, hi, unit = TABLE[k]
        return name, _TYPES[kind], self.values[k], lo, hi, default, unit
