"""The parameter table: one place for every tunable (name, type, default, min, max, unit, description),
bounds enforced on set, saved to the board's filesystem and reloaded at boot."""

# type: "i" integer, "f" float, "b" bool (0/1)
TABLE = (
    ("LOOP_HZ", "i", 100, 10, 400, "Hz", "control loop rate"),
    ("TELEM_HZ", "i", 10, 0, 100, "Hz", "telemetry rate (0 = off)"),
    ("HDG_KP", "f", 2.0, 0.0, 20.0, "rad/rad", "heading control proportional gain"),
    ("HDG_KI", "f", 0.0, 0.0, 5.0, "1/s", "heading control integral gain (0 = P only, as in the paper)"),
    ("HDG_I_MAX", "f", 0.8, 0.0, 1.5708, "rad", "largest theta2 the integral term may contribute"),
    ("HDG_SLEW", "f", 3.0, 0.1, 20.0, "rad/s", "slew limit of the theta2 command"),
    ("THETA2_MAX", "f", 1.5708, 0.1, 1.5708, "rad", "theta2 saturation"),
    ("HDG_SOURCE", "i", 0, 0, 1, "", "heading used: 0 sample at theta1 = 0 (paper), 1 revolution average"),
    ("PHASE_KP", "f", 3.0, 0.0, 20.0, "1/s", "symmetric mode: motor-2 speed correction per rad of phase error"),
    ("FREQ_MAX", "f", 1.6, 0.1, 1.7, "Hz", "highest accepted tail-beat frequency"),
    ("FS_LINK_MS", "i", 3000, 100, 60000, "ms", "host-link silence (while swimming) before the failsafe"),
    ("FS_SERVO_MISS", "i", 10, 1, 1000, "", "consecutive failed servo reads before the failsafe"),
    ("FS_IMU_MS", "i", 500, 50, 10000, "ms", "IMU silence before the failsafe"),
    ("FS_BATT_MV", "i", 10500, 6000, 12600, "mV", "battery voltage below which the low-battery timer runs"),
    ("FS_BATT_MS", "i", 2000, 0, 60000, "ms", "time below FS_BATT_MV before the failsafe"),
    ("DXL_TIMEOUT_US", "i", 3000, 300, 50000, "us", "servo reply timeout"),
    ("DXL_RETRIES", "i", 1, 0, 5, "", "retries of a failed servo read within a cycle"),
    ("IMU_TIMEOUT_US", "i", 5000, 500, 50000, "us", "IMU reply timeout"),
)

INT, FLOAT, BOOL = 1, 2, 3  # fishlink PARAM_TYPE
_TYPES = {"i": INT, "f": FLOAT, "b": BOOL}


class Params:
    def __init__(self, storage=None):
        self.storage = storage
        self.index = {}
        self.values = []
        for k, row in enumerate(TABLE):
            self.index[row[0]] = k
            self.values.append(row[2])
        self.loaded = False
        if storage is not None:
            saved = storage.load()
            if isinstance(saved, dict):
                for name in saved:
                    try:
                        self.set(name, saved[name])
                    except ValueError:
                        pass  # a stale or bad entry: keep the default
                self.loaded = True

    def __len__(self):
        return len(TABLE)

    def get(self, name):
        return self.values[self.index[name]]

    def find(self, name):
        """Index of a parameter, or -1."""
        return self.index.get(name, -1)

    def set(self, name, value):
        """Set with bounds; ValueError (naming it) if unknown or out of range. Returns the stored value."""
        k = self.index.get(name, -1)
        if k < 0:
            raise ValueError(name + ": unknown parameter")
        _, kind, _, lo, hi, _, _ = TABLE[k]
        if kind == "f":
            value = float(value)
        else:
            if value != int(value):
                raise ValueError(name + ": must be an integer")
            value = int(value)
        if value < lo or value > hi:
            raise ValueError(name + ": outside [" + str(lo) + ", " + str(hi) + "]")
        self.values[k] = value
        return value

    def save(self):
        if self.storage is None:
            raise OSError("no storage")
        out = {}
        for k, row in enumerate(TABLE):
            out[row[0]] = self.values[k]
        self.storage.save(out)

    def reset(self):
        for k, row in enumerate(TABLE):
            self.values[k] = row[2]

    def describe(self, k):
        """(name, fishlink type, value, min, max, default, unit) of parameter k."""
        name, kind, default, lo, hi, unit, _ = TABLE[k]
        return name, _TYPES[kind], self.values[k], lo, hi, default, unit
