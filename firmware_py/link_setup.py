"""LinkAuth's rare work, loaded when it is needed and forgotten after (firmware_py.link_auth._rare): reading the
saved signing state at boot, answering a KEY_SET."""

from firmware_py.gen import fishlink_msgs as fl
from firmware_py.link_auth import MAX_LINKS
from firmware_py.signing import TS_HALF_MASK


def load_state(auth):
    """The saved clock and per-link timestamps into `auth`; problems go to its boot_errors."""
    if getattr(auth.store, "mirrored", False):  # two copies: the newer clock of those that can be read
        saved, errors = auth.store.load(_clock_rank)
        auth.boot_errors.extend(auth.store.notes)
    else:
        saved, errors = auth.store.load()
    if errors is not None:
        auth.boot_errors.extend(errors)
    if (errors is not None or saved is None) and auth.state == fl.AUTH_KEYED:
        # the clock starts again at 2015: a frame recorded before may act once (flash --key sets it now)
        auth.boot_errors.append("signing clock lost: replay possible; flash the key")
    if errors is not None or saved is None:
        return
    try:
        auth.clock_hi, auth.clock_lo = _halves(saved["clock"])
        if "evicted" in saved:
            auth.evicted_hi, auth.evicted_lo = _halves(saved["evicted"])
        links = saved["links"]
        for k in range(min(len(links), MAX_LINKS)):
            link_id = links[k][0]
            if not 0 <= link_id <= 255:
                raise ValueError("link id")
            auth.link_ids[k] = link_id
            auth.link_hi[k], auth.link_lo[k] = _halves(links[k][1:])
            auth.n_links = k + 1
    except (KeyError, IndexError, TypeError, ValueError):
        auth.n_links = 0
        kept = auth.store.set_aside()
        auth.boot_errors.append(auth.store.describe() + ": not signing state" + (", kept as .bad" if kept else ""))
    auth.sent_hi, auth.sent_lo = auth.clock_hi, auth.clock_lo


def key_set(auth, msg, spec_ok):
    """Answer a KEY_SET (already admitted): the ACK goes out under the key in force, then the new one
    takes over."""
    out = auth.outbox
    rid = fl.KeySet.MSG_ID
    if not spec_ok:
        out.ack(msg.token, rid, 0, fl.RESULT_REJECTED, fl.REASON_SPEC_MISMATCH, "host speaks another spec")
        return
    if msg.action == fl.KEY_ACTION_REMOVE:
        if auth.state != fl.AUTH_KEYED:
            out.ack(msg.token, rid, 0, fl.RESULT_REJECTED, fl.REASON_NO_KEY, "no key installed")
            return
        try:
            auth.key_file.remove()
        except OSError:
            out.ack(msg.token, rid, 0, fl.RESULT_FAILED, fl.REASON_STORAGE_ERROR, "key file not removed")
            return
        out.ack(msg.token, rid, 0, fl.RESULT_ACCEPTED, fl.REASON_NONE, "key removed: link unsigned")
        auth.mac = None
        auth.state = fl.AUTH_NONE
        out.enc.signer = None
        return
    if msg.action != fl.KEY_ACTION_INSTALL:
        out.ack(msg.token, rid, 0, fl.RESULT_UNSUPPORTED, fl.REASON_UNKNOWN_COMMAND, "unknown key action")
        return
    key = bytearray(msg.key)
    if auth.mac is not None:  # unwrap: new key XOR HMAC(old key, label + LINK_ID + TIMESTAMP)
        pad = auth.mac.hmac.digest(fl.KEY_WRAP_LABEL + bytes(auth.block))
        for j in range(fl.KEY_BYTES):
            key[j] ^= pad[j]
    blank = 0
    for b in key:
        blank |= b
    if not blank:
        out.ack(msg.token, rid, 0, fl.RESULT_REJECTED, fl.REASON_OUT_OF_RANGE, "an all-zero key")
        return
    try:
        auth.key_file.save(bytes(key))
    except OSError:
        out.ack(msg.token, rid, 0, fl.RESULT_FAILED, fl.REASON_STORAGE_ERROR, "key file not written")
        return
    out.ack(msg.token, rid, 0, fl.RESULT_ACCEPTED, fl.REASON_NONE, "key installed: link signed")
    auth.use_key(bytes(key))


def _clock_rank(saved):
    """A saved state's clock, to take the newer of two copies (None: not signing state)."""
    try:
        return _halves(saved["clock"])
    except (KeyError, IndexError, TypeError, ValueError):
        return None


def _halves(pair):
    hi, lo = pair[0], pair[1]
    if not (isinstance(hi, int) and isinstance(lo, int) and 0 <= hi <= TS_HALF_MASK and 0 <= lo <= TS_HALF_MASK):
        raise ValueError("timestamp")
    return hi, lo
