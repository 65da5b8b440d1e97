"""The fish's end of signed fishlink (protocol/README.md section 3.1): its key, its signing clock, the newest
timestamp accepted per link id, and the verdict on every host frame.

With a key (state KEYED) a host frame is admitted only if it is signed, its signature is good and its timestamp
is newer than the last accepted from its link id (a link id not seen yet: newer than the fish's clock less 60
s, and than any link id forgotten to make room), and, once a frame set the clock this boot, not more than 60 s
ahead of it; anything else is refused (never acted on, never keeping the link alive), counted, and reported by
one STATUS_TEXT at most every TEXT_EVERY_MS. At most VERIFY_PER_CYCLE signatures are checked a cycle (and
STOP_VERIFY_PER_CYCLE more for STOP-shaped frames), so a flood of signed-looking frames costs bounded time and
never drowns a STOP. The fish's clock runs with its uptime and jumps to any newer timestamp it accepts; with the
per-link timestamps it is saved when a command, parameter write or key change is admitted (before it acts; not
more often than PERSIST_MIN_MS) and otherwise at most every PERSIST_EVERY_MS, so after a reboot only newer
frames are admitted. A key file that cannot be read locks the link (LOCKED: everything refused) until a key is
flashed. Without a key (NONE) the fish takes every frame, as fishlink 2 did.
"""

from firmware_py.gen import fishlink_msgs as fl
from firmware_py.ondemand import load_once
from firmware_py.signing import TS_HALF_MASK, FrameMac, newer, read_hi, read_lo, write_ts

MAX_LINKS = 8  # link ids remembered; a new one replaces the one heard from longest ago
VERIFY_PER_CYCLE = 16
# and as many more for frames shaped as a STOP (a COMMAND whose command byte says STOP: looked at before the
# signature, only to pick the budget): 16 bad frames ahead of the key holder's STOP in one cycle dropped it
STOP_VERIFY_PER_CYCLE = 16
STOP_BYTE_AT = fl.HEADER_LEN + 2  # COMMAND: token u16, then command u8 (tests/test_signing.py checks it)
PERSIST_EVERY_MS = 10000
# an acting frame (command, parameter write) is saved before it acts, but not more often than this: every SWIM of
# a UI sending ten a second was a flash write in the cycle (wear); the ones admitted within it are saved at its
# end, so a power cut inside it leaves them (the host's latest commands) replayable once. KEY_SET: always at once.
PERSIST_MIN_MS = 1000
TEXT_EVERY_MS = 5000
# verdicts
OK = 0
UNSIGNED = 1
BAD_SIGNATURE = 2
REPLAYED = 3
BUSY = 4
LOCKED = 5
FUTURE = 6
_ACTS = (fl.Command.MSG_ID, fl.ParamSet.MSG_ID, fl.ParamStore.MSG_ID, fl.KeySet.MSG_ID)
_SPAN = TS_HALF_MASK + 1


class LinkAuth:
    def __init__(self, key_file, state_store, outbox):
        self.key_file = key_file
        self.store = state_store
        self.outbox = outbox
        self.mac = None
        self.state = fl.AUTH_NONE
        self.clock_hi = 0  # the fish's signing clock, 10 us units, as 24-bit halves
        self.clock_lo = 0
        self.sent_hi = 0  # the last timestamp the fish signed with
        self.sent_lo = 0
        self.n_links = 0
        self.link_ids = bytearray(MAX_LINKS)
        self.link_hi = [0] * MAX_LINKS
        self.link_lo = [0] * MAX_LINKS
        self.link_seen = [0] * MAX_LINKS  # admission order, for replacing the stalest
        self.evicted_hi = 0  # the newest timestamp of a link id forgotten to make room (a floor for new ones)
        self.evicted_lo = 0
        self.synced = False  # a frame was admitted this boot: the clock is the hosts' (FUTURE applies)
        self._order = 0
        self.rejected = 0  # every refused frame (TELEMETRY.auth_rejected, wraps at 2**16)
        self.counts = [0, 0, 0, 0, 0, 0, 0]  # by verdict, since the last report
        self.block = bytearray(7)  # LINK_ID and TIMESTAMP of the last admitted frame (the key wrap needs them)
        self.verifies_left = VERIFY_PER_CYCLE
        self.stop_verifies_left = STOP_VERIFY_PER_CYCLE
        self.last_refused = OK  # the verdict of the last refusal
        self.dirty = False
        self.act_pending = False  # an acting frame admitted, not saved yet (PERSIST_MIN_MS)
        self.persist_failed = False
        self._persist_ms = PERSIST_MIN_MS  # the first acting frame is saved at once
        self._text_ms = 0
        self.boot_errors = []

    # -- boot -----------------------------------------------------------------------------------------------
    def load(self):
        """Read the key and the saved timestamps; problems go to boot_errors (sent as STATUS_TEXT)."""
        if self.key_file is None:
            return
        key, error = self.key_file.load()
        if error is not None:
            self.state = fl.AUTH_LOCKED
            self.boot_errors.append(error + ": link locked, flash a key")
        elif key is not None:
            self.use_key(key)
        if self.store is not None:
            _rare("load_state")(self)

    def use_key(self, key):
        self.mac = FrameMac(key)
        self.state = fl.AUTH_KEYED
        self.outbox.enc.signer = self

    # -- every cycle ------------------------------------------------------------------------------------------
    def tick(self, step_ms):
        lo = self.clock_lo + step_ms * fl.TS_UNITS_PER_MS
        while lo >= _SPAN:
            lo -= _SPAN
            self.clock_hi += 1
        self.clock_lo = lo
        self.verifies_left = VERIFY_PER_CYCLE
        self.stop_verifies_left = STOP_VERIFY_PER_CYCLE
        self._persist_ms += step_ms
        if self.dirty and (self._persist_ms >= PERSIST_EVERY_MS or (self.act_pending
                                                                   and self._persist_ms >= PERSIST_MIN_MS)):
            self.persist()
        self._text_ms += step_ms
        if self._text_ms >= TEXT_EVERY_MS:
            self._text_ms = 0
            self._report()

    def _report(self):
        c = self.counts
        total = c[1] + c[2] + c[3] + c[4] + c[5] + c[6]
        if not total:
            return
        self.outbox.text(fl.SEVERITY_WARNING, "refused " + str(total) + ": " + str(c[1]) + " unsigned, " + str(c[2])
                         + " bad sig, " + str(c[3]) + " replayed")
        if c[6]:  # a host whose clock is ahead of the link's: it should know why nothing it sends acts
            self.outbox.text(fl.SEVERITY_WARNING, str(c[6]) + " timestamped over 60 s ahead of the fish")
        for k in range(7):
            c[k] = 0

    # -- host frames -----------------------------------------------------------------------------------------
    def admit(self, buf, i, n, signed, mid):
        """True if the host frame at buf[i:i + n] may be acted on; a refused one is counted."""
        if self.state == fl.AUTH_NONE:
            return True
        if self.state == fl.AUTH_LOCKED:
            return self._refuse(LOCKED)
        if not signed:
            return self._refuse(UNSIGNED)
        if self.verifies_left > 0:
            self.verifies_left -= 1
        elif self.stop_verifies_left > 0 and mid == fl.Command.MSG_ID and n > STOP_BYTE_AT \
                and buf[i + STOP_BYTE_AT] == fl.CMD_STOP:
            self.stop_verifies_left -= 1  # STOP's own budget: a flood of other frames never drowns it
        else:
            return self._refuse(BUSY)
        if not self.mac.check(buf, i, n):
            return self._refuse(BAD_SIGNATURE)
        at = i + n - fl.SIG_LEN
        link_id = buf[at]
        hi = read_hi(buf, at + 1)
        lo = read_lo(buf, at + 1)
        k = self._find(link_id)
        if k >= 0:
            if not newer(hi, lo, self.link_hi[k], self.link_lo[k]):
                return self._refuse(REPLAYED)
        elif not self._new_link_fresh(hi, lo):
            return self._refuse(REPLAYED)
        if self.synced and self._ahead(hi, lo):
            return self._refuse(FUTURE)
        if k < 0:
            k = self._slot(link_id)
        self.synced = True
        self.link_hi[k] = hi
        self.link_lo[k] = lo
        self._order += 1
        self.link_seen[k] = self._order & 0x3FFFFFFF
        if newer(hi, lo, self.clock_hi, self.clock_lo):
            self.clock_hi = hi
            self.clock_lo = lo
        for j in range(7):
            self.block[j] = buf[at + j]
        self.dirty = True
        if mid in _ACTS:
            if mid == fl.KeySet.MSG_ID or self._persist_ms >= PERSIST_MIN_MS:
                self.persist()  # before it acts: after a power cut it cannot be replayed
            else:
                self.act_pending = True  # saved at PERSIST_MIN_MS (tick)
        return True

    def _new_link_fresh(self, hi, lo):
        """A link id not remembered: newer than the fish's clock less NEW_LINK_WINDOW, and than every link id
        forgotten (an evicted id's captured frames are not new)."""
        floor_lo = self.clock_lo - fl.NEW_LINK_WINDOW
        floor_hi = self.clock_hi
        if floor_lo < 0:
            floor_lo += _SPAN
            floor_hi -= 1
        return newer(hi, lo, floor_hi, floor_lo) and newer(hi, lo, self.evicted_hi, self.evicted_lo)

    def _ahead(self, hi, lo):
        """More than NEW_LINK_WINDOW ahead of the fish's clock (once a frame set it this boot): a key holder's
        clock gone wrong would otherwise drag the fish's clock along and lock every other host out, for good."""
        ceil_lo = self.clock_lo + fl.NEW_LINK_WINDOW
        ceil_hi = self.clock_hi
        if ceil_lo >= _SPAN:
            ceil_lo -= _SPAN
            ceil_hi += 1
        return newer(hi, lo, ceil_hi, ceil_lo)

    def _refuse(self, verdict):
        self.last_refused = verdict
        self.rejected = (self.rejected + 1) & 0xFFFF
        self.counts[verdict] += 1
        return False

    def _find(self, link_id):
        for k in range(self.n_links):
            if self.link_ids[k] == link_id:
                return k
        return -1

    def _slot(self, link_id):
        if self.n_links < MAX_LINKS:
            k = self.n_links
            self.n_links += 1
        else:
            k = 0
            for j in range(1, MAX_LINKS):
                if self.link_seen[j] < self.link_seen[k]:
                    k = j
            if newer(self.link_hi[k], self.link_lo[k], self.evicted_hi, self.evicted_lo):
                self.evicted_hi = self.link_hi[k]  # the floor of every link id from now on
                self.evicted_lo = self.link_lo[k]
        self.link_ids[k] = link_id
        return k

    def persist(self):
        """Save the clock and the per-link timestamps (allocates: at most once per PERSIST_EVERY_MS, and on
        commands: at most once per PERSIST_MIN_MS)."""
        self._persist_ms = 0
        self.act_pending = False
        if self.store is None:
            return
        links = []
        for k in range(self.n_links):
            links.append([self.link_ids[k], self.link_hi[k], self.link_lo[k]])
        try:
            self.store.save({"clock": [self.clock_hi, self.clock_lo], "links": links,
                             "evicted": [self.evicted_hi, self.evicted_lo]})
            self.dirty = False
            if self.persist_failed:
                self.persist_failed = False
                self.outbox.text(fl.SEVERITY_NOTICE, "signing state saved again")
        except OSError:
            if not self.persist_failed:
                self.persist_failed = True
                self.outbox.text(fl.SEVERITY_ERROR, "signing state not saved: replay after reboot possible")

    # -- the fish's own frames -----------------------------------------------------------------------------------
    def sign_into(self, b, n):
        """LinkEncoder's signer: the block after the n-byte frame, at a timestamp after every one before."""
        hi, lo = self.clock_hi, self.clock_lo
        if not newer(hi, lo, self.sent_hi, self.sent_lo):
            hi, lo = self.sent_hi, self.sent_lo + 1
            if lo >= _SPAN:
                lo = 0
                hi += 1
        self.sent_hi = hi
        self.sent_lo = lo
        b[n] = fl.FISH_LINK_ID
        write_ts(b, n + 1, hi, lo)
        self.mac.sign(b, 0, n + fl.SIG_LEN)

    # -- KEY_SET --------------------------------------------------------------------------------------------------
    def key_set(self, msg, spec_ok):
        """Answer a KEY_SET (already admitted): firmware_py.link_setup.key_set."""
        _rare("key_set")(self, msg, spec_ok)


def _rare(name):
    """A function of firmware_py.link_setup, the module for LinkAuth's rare work (reading its state at boot, a
    KEY_SET), loaded for it and forgotten after: the heap of a running fish does not hold its code."""
    return getattr(load_once("firmware_py.link_setup"), name)
