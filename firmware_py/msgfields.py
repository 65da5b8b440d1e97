"""Message fields by their spec names, for self-tests, tests and tools (the fish itself never imports this: on
a board every function is heap). A char[N] field is a str, a bytes[N] field bytes, a u32 one int."""

from firmware_py.fishlink import get_text, set_text
from firmware_py.message import BYTES, CHAR, U32_LO


def fields(cls):
    """The spec's field names of a message class, in wire order."""
    out = []
    slots = cls.SLOTS
    layout = cls.LAYOUT
    for k in range(len(slots)):
        if layout[k] == U32_LO:
            out.append(slots[k][:-3])
        elif k == 0 or layout[k - 1] != U32_LO:
            out.append(slots[k])
    return tuple(out)


def _code(msg, name):
    """The layout code of field `name` (U32_LO for a u32), -1 if the message has none."""
    slots = msg.SLOTS
    for k in range(len(slots)):
        if slots[k] == name or (msg.LAYOUT[k] == U32_LO and slots[k] == name + "_lo"):
            return msg.LAYOUT[k]
    return -1


def get_field(msg, name):
    """A field's value as the spec defines it (allocates)."""
    c = _code(msg, name)
    if c < 0:
        raise ValueError(msg.NAME + "." + name + ": unknown field")
    if c == U32_LO:
        return (getattr(msg, name + "_hi") << 16) | getattr(msg, name + "_lo")
    if c >= BYTES:
        return bytes(getattr(msg, name))
    if c >= CHAR:
        return get_text(getattr(msg, name))
    return getattr(msg, name)


def set_field(msg, name, value):
    """Set a field by its spec name (str for char[N], bytes for bytes[N], one int for a u32); ValueError names
    an unknown field or a wrong value."""
    c = _code(msg, name)
    if c < 0:
        raise ValueError(msg.NAME + "." + name + ": unknown field")
    if c == U32_LO:
        if not isinstance(value, int) or value < 0 or value >> 32:
            raise ValueError(msg.NAME + "." + name + ": not an integer in [0, 2**32)")
        setattr(msg, name + "_hi", value >> 16)
        setattr(msg, name + "_lo", value & 0xFFFF)
    elif c >= BYTES:
        current = getattr(msg, name)
        if len(value) != len(current):
            raise ValueError(msg.NAME + "." + name + ": must be " + str(len(current)) + " bytes")
        for i in range(len(current)):
            current[i] = value[i]
    elif c >= CHAR:
        set_text(getattr(msg, name), value)
    else:
        setattr(msg, name, value)


def is_bytes(msg, name):
    """True if `name` is a bytes[N] field (raw bytes, not text)."""
    return _code(msg, name) >= BYTES
