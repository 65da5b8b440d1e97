"""Run every golden vector through the firmware codecs. Runs under MicroPython and CPython alike.

    micropython -m firmware_py.selftest_vectors protocol/vectors
Prints one line per failure and a last line 'vectors: N checked, M failed'; exit status 1 on failure.
"""

import json
import sys

from firmware_py.dxl2_full import FullEncoder, FullReceiver
from firmware_py.fishlink import LinkEncoder, LinkReceiver
from firmware_py.framing import crc16
from firmware_py.gen.fishlink_msgs import KEY_WRAP_LABEL, MESSAGE_CLASSES, SIG_LEN
from firmware_py.msgfields import get_field, is_bytes, set_field
from firmware_py.signing import FrameMac, Hmac, newer, read_hi, read_lo

_failures = []
_checked = [0]


def unhex(text):
    text = text.replace(" ", "")
    out = bytearray(len(text) // 2)
    for i in range(len(out)):
        out[i] = int(text[2 * i : 2 * i + 2], 16)
    return bytes(out)


def check(name, ok, detail=""):
    _checked[0] += 1
    if not ok:
        _failures.append(name + ": " + detail)


def load(vector_dir, name):
    with open(vector_dir + "/" + name + ".json") as f:
        return json.load(f)


def dxl_vectors(vectors):
    enc = FullEncoder(256)
    rx = FullReceiver(512, 512)
    for v in vectors:
        name = v["name"]
        if v["kind"] == "crc_check":
            data = unhex(v["hex"])
            check(name, crc16(data, 0, len(data), 0) == v["crc"], "CRC check value")
            continue
        wire = unhex(v["wire"])
        e = v["expect"]
        params = unhex(e["params"])
        # decode, whole and byte at a time
        for split in (0, 1):
            rx.reset()
            if split:
                got = 0
                for i in range(len(wire)):
                    rx.feed(wire[i : i + 1])
                    got = got or rx.poll_packet()
                m = got
            else:
                rx.feed(wire)
                m = rx.poll_packet()
            ok = m > 0 and rx.id == e["id"] and rx.instruction == e["instruction"]
            ok = ok and rx.error == (-1 if e["error"] is None else e["error"])
            ok = ok and bytes(rx.packet[rx.params_start : rx.params_start + rx.params_len]) == params
            check(name + (" (bytewise)" if split else " (decode)"), ok, "decoded differently")
        # encode
        if v["kind"] == "instruction":
            n = enc.raw(e["id"], e["instruction"], params, len(params))
        elif v["kind"] == "status":
            n = enc.status(e["id"], e["error"], params, len(params))
        else:
            continue
        check(name + " (encode)", bytes(enc.buf[:n]) == wire, "encoded " + bytes(enc.buf[:n]).hex())


def _class(name):
    for c in MESSAGE_CLASSES:
        if c.NAME == name:
            return c
    return None


def fishlink_vectors(vectors):
    for v in vectors:
        name = v["name"]
        wire = unhex(v["wire"])
        cls = _class(v["message"])
        from_fish = v["sender"] == "FISH"
        # decode, by a receiver of that side's frames
        rx = LinkReceiver(from_fish)
        rx.feed(wire)
        mid = rx.poll_message()
        ok = mid == cls.MSG_ID and rx.seq == v["seq"]
        if ok:
            msg = rx.decode_into(cls())
            for key in v["fields"]:
                value = get_field(msg, key)
                if is_bytes(msg, key):
                    value = _hex(value)
                if value != v["fields"][key]:
                    ok = False
                    _failures.append(name + ": field " + key + " = " + str(value))
        check(name + " (decode)", ok, "decoded differently")
        # a receiver of the other side's frames drops it as foreign
        other = LinkReceiver(not from_fish)
        other.feed(wire)
        check(name + " (other side)", other.poll_message() < 0 and other.foreign == 1, "not dropped as foreign")
        # encode
        msg = cls()
        for key in v["fields"]:
            value = v["fields"][key]
            set_field(msg, key, unhex(value) if is_bytes(msg, key) else value)
        enc = LinkEncoder(from_fish)
        enc.seq = v["seq"]
        frame = bytes(enc.encode(msg))
        check(name + " (encode)", frame == wire, "encoded " + frame.hex())


def fishlink_streams(vectors):
    for v in vectors:
        stream = unhex(v["stream"])
        for step in (len(stream), 1, 5):  # whole, a byte at a time, odd chunks
            rx = LinkReceiver(v["receiver"] == "FISH")
            got = []
            for i in range(0, len(stream), step):
                rx.feed(stream, min(step, len(stream) - i), i)
                mid = rx.poll_message()
                while mid >= 0:
                    got.append((_class_name(mid), rx.seq))
                    mid = rx.poll_message()
            want = [(e["message"], e["seq"]) for e in v["expect"]]
            check(v["name"] + " (chunks of " + str(step) + ")", got == want and rx.foreign == v["foreign"],
                  "found " + str(got) + ", foreign " + str(rx.foreign))


def _hex(data):
    return " ".join("%02X" % b for b in data)


def fishlink_signed(vectors):
    """What the fish's receiver and signing make of signed frames: the verdict (signature, then the timestamp
    against the newest accepted for that link id), link id and timestamp; and the KEY_SET key wrap."""
    for v in vectors:
        name = v["name"]
        if "wrapped" in v:
            pad = Hmac(unhex(v["old_key"])).digest(KEY_WRAP_LABEL + bytes((v["link_id"],))
                                                   + v["timestamp"].to_bytes(6, "little"))
            new = unhex(v["new_key"])
            wrapped = bytes(new[k] ^ pad[k] for k in range(len(new)))
            check(name, _hex(wrapped) == v["wrapped"], "wrapped " + _hex(wrapped))
            continue
        rx = LinkReceiver(v["receiver"] == "FISH")
        rx.feed(unhex(v["wire"]))
        mid = rx.poll_message()
        ok = mid >= 0 and _class_name(mid) == v["message"] and rx.seq == v["seq"]
        auth = "?"
        if ok and not rx.signed:
            auth = "UNSIGNED"
        elif ok:
            i, n = rx.frame_start, rx.frame_len
            at = i + n - SIG_LEN
            link_id, hi, lo = rx.buf[at], read_hi(rx.buf, at + 1), read_lo(rx.buf, at + 1)
            ok = link_id == v["link_id"] and (hi << 24 | lo) == v["timestamp"]
            if not FrameMac(unhex(v["key"])).check(rx.buf, i, n):
                auth = "BAD_SIGNATURE"
            else:
                prior = v["prior"].get(str(link_id))
                fresh = prior is None or newer(hi, lo, prior >> 24, prior & 0xFFFFFF)
                auth = "VERIFIED" if fresh else "REPLAYED"
        check(name, ok and auth == v["auth"], "auth " + auth)


def _class_name(mid):
    for c in MESSAGE_CLASSES:
        if c.MSG_ID == mid:
            return c.NAME
    return "?"


def main(vector_dir):
    for name in ("dxl_emanual", "dxl_stuffing", "dxl_xc430"):
        dxl_vectors(load(vector_dir, name))
    fishlink_vectors(load(vector_dir, "fishlink"))
    fishlink_streams(load(vector_dir, "fishlink_streams"))
    fishlink_signed(load(vector_dir, "fishlink_signed"))
    for line in _failures:
        print("FAIL", line)
    print("vectors:", _checked[0], "checked,", len(_failures), "failed")
    return 1 if _failures else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
