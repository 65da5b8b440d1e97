"""Small files on the host filesystem or a board's flash, written atomically: parameters and the signing
state as JSON (a file that cannot be read as JSON is moved aside to `<file>.bad`, never overwritten by the
next save, and reported), and the signing key (32 raw bytes; `KeyFile`)."""

import json
import os

MAX_FILE_BYTES = 4096  # a params file is a few hundred bytes: anything larger is not ours


class FileStorage:
    def __init__(self, config, default_path="crankfish_params.json", config_key="params_file"):
        self.path = config.get(config_key, default_path)

    def describe(self):
        """The file's name (its base name: it goes into 50-character STATUS_TEXTs)."""
        return self.path.rsplit("/", 1)[-1]

    def load(self):
        """(values, None), (None, None) if there is no file, or (None, [error lines]) if it is unreadable (then
        it has been moved aside). The file is read as bytes and trusted in nothing: any byte string gives one of
        these three, never an exception (a damaged file must not stop the boot)."""
        try:
            f = open(self.path, "rb")
        except OSError:
            return None, None
        try:
            data = f.read(MAX_FILE_BYTES + 1)
        except OSError as exc:
            f.close()
            return None, [self.describe() + ": unreadable (" + str(exc) + ")", self.describe() + ": defaults used"]
        f.close()
        if len(data) > MAX_FILE_BYTES:
            return None, self._bad("over " + str(MAX_FILE_BYTES) + " bytes")
        for b in data:  # JSON as we write it is printable ASCII: a byte outside is damage, not text
            if b > 0x7E or (b < 0x20 and b not in (9, 10, 13)):
                return None, self._bad("not text (byte " + str(b) + ")")
        try:
            return json.loads(data.decode()), None
        except Exception as exc:  # ValueError, and whatever else a parser meets in hostile bytes (deep nesting)
            return None, self._bad("not valid JSON (" + type(exc).__name__ + ")")

    def _bad(self, why):
        kept = self.set_aside()
        name = self.describe()
        return [name + ": " + why, name + ": defaults used" + (", kept as .bad" if kept else "")]

    def set_aside(self):
        """Rename the file to <file>.bad; the new name, or None if that failed."""
        bad = self.path + ".bad"
        try:
            os.rename(self.path, bad)
        except OSError:
            return None
        return bad

    def save(self, values):
        """Written to <file>.tmp, then renamed over the file: a power cut leaves the old file or the new one."""
        tmp = self.path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(values, f)
        os.rename(tmp, self.path)

    def remove(self):
        try:
            os.remove(self.path)
        except OSError:
            pass


class MirroredStorage:
    """Two FileStorages of the same values, both written at every save, so one file deleted or damaged loses
    nothing: load(rank) takes the copy with the highest rank(values) (None: not valid), and says in `notes` what
    was wrong with the other. The signing state's (firmware_py.link_auth): one lost file turned replay
    protection off."""

    mirrored = True

    def __init__(self, first):
        self.first = first
        self.second = FileStorage({}, first.path + ".b")
        self.notes = []

    def describe(self):
        return self.first.describe()

    def load(self, rank=None):
        """(values, None) of the best copy, (None, None) if neither exists, (None, errors) if neither serves."""
        best = None
        best_rank = None
        errors = []
        for store in (self.first, self.second):
            values, bad = store.load()
            if bad is not None:
                errors.extend(bad)
                continue
            if values is None:
                continue
            r = rank(values) if rank is not None else 0
            if r is None:
                errors.append(store.describe() + ": not valid")
                continue
            if best is None or r > best_rank:
                best, best_rank = values, r
        if best is None:
            return None, (errors or None)
        self.notes = errors
        return best, None

    def set_aside(self):
        self.second.set_aside()
        return self.first.set_aside()

    def save(self, values):
        """Both copies, each atomically; an OSError of either is raised once both were tried."""
        failed = None
        for store in (self.first, self.second):
            try:
                store.save(values)
            except OSError as exc:
                failed = exc
        if failed is not None:
            raise failed

    def remove(self):
        self.first.remove()
        self.second.remove()


class KeyFile:
    """The fish's signing key: a file of exactly KEY_BYTES raw bytes. Never read back over the link."""

    def __init__(self, config, default_path="crankfish.key", size=32):
        self.path = config.get("key_file", default_path)
        self.size = size

    def load(self):
        """(key, None); (None, None) if there is no key file; (None, error) if it is not a key (then it has been
        moved aside to <file>.bad)."""
        try:
            f = open(self.path, "rb")
        except OSError:
            return None, None
        try:
            key = f.read(self.size + 1)
        except OSError as exc:
            f.close()
            return None, "key file unreadable (" + str(exc) + ")"
        f.close()
        if len(key) != self.size:
            try:
                os.rename(self.path, self.path + ".bad")
            except OSError:
                pass
            return None, "key file is not " + str(self.size) + " bytes"
        return key, None

    def save(self, key):
        tmp = self.path + ".tmp"
        with open(tmp, "wb") as f:
            f.write(key)
        os.rename(tmp, self.path)

    def remove(self):
        os.remove(self.path)
