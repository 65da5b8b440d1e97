"""What an unhandled exception leaves behind: the crash record, kept across the reset that follows it.

The boot (firmware_py.boot.run) runs the fish inside one handler. An exception that escapes the loop is written
here (its type, message and the file:line it was raised at, and how many crashes came in a row), then the board
resets (machine.reset(); on the unix port the fish starts again in the same process). The next boot reports the
record in STATUS_TEXTs; after SAFE_AFTER crashes in a row it boots into safe mode instead (defaults, no state
files, propulsion off, FAULT SAFE_MODE with the cause); a boot that then runs CLEAN_MS without a crash clears
the count. The record is a small JSON file on the board's filesystem, read as bytes without trust
(firmware_py.hal.storage)."""

SAFE_AFTER = 3  # crashes in a row before the fish boots into safe mode
CLEAN_MS = 30000  # a boot that runs this long without a crash ends the row
TEXT_MAX = 96  # the cause kept (two STATUS_TEXTs)


class CrashRecord:
    """The crash count and last cause in a FileStorage (or None: nothing kept). `count` crashes in a row,
    `cause` the last one's text; `errors` what was wrong with the file (reported at boot)."""

    def __init__(self, store):
        self.store = store
        self.count = 0
        self.cause = ""
        self.errors = []
        if store is None:
            return
        saved, errors = store.load()
        if errors is not None:
            self.errors = errors
            return
        if saved is None:
            return
        count = saved.get("count") if isinstance(saved, dict) else None
        cause = saved.get("cause") if isinstance(saved, dict) else None
        if isinstance(count, int) and not isinstance(count, bool) and 0 <= count < 1000 and isinstance(cause, str):
            self.count = count
            self.cause = cause[:TEXT_MAX]
        else:
            kept = store.set_aside()
            self.errors = [store.describe() + ": not a crash record" + (", kept as .bad" if kept else "")]

    def safe_mode(self):
        return self.count >= SAFE_AFTER

    def crashed(self, exc):
        """Record one crash (count + 1, its cause); never raises (the fish is already going down)."""
        self.count += 1
        try:  # the report's code loads only now (the heap of a running fish does not hold it)
            from firmware_py.crash_report import describe

            self.cause = describe(exc)
        except Exception:  # noqa: BLE001 (no heap left for the module, even after the fish went: the type)
            self.cause = type(exc).__name__
        self._save()

    def clear(self):
        """The row of crashes ended (a clean run, or a reboot the host asked for)."""
        if self.count == 0 and not self.cause:
            return
        self.count = 0
        self.cause = ""
        if self.store is not None:
            try:
                self.store.remove()
            except OSError:
                pass

    def _save(self):
        if self.store is None:
            return
        try:
            self.store.save({"count": self.count, "cause": self.cause})
        except Exception:
            pass

    def boot_lines(self):
        """The STATUS_TEXT lines (50 characters each) that report the last crash at boot, or []."""
        if not self.count:
            return []
        head = "last reset: crash " + str(self.count) + " in a row"
        if self.safe_mode():
            head = "SAFE MODE: " + str(self.count) + " crashes in a row"
        what, _, where = self.cause.partition(" @ ")
        lines = [head, what[:50]]
        if where:
            lines.append("at " + where[:47])
        return lines
