"""The report of a crash (its cause as one line, its traceback): loaded only when the fish crashes
(firmware_py.crash), so a running fish's heap does not hold it."""

from firmware_py.crash import TEXT_MAX


def describe(exc):
    """'TypeName: message @ file.py:line', at most TEXT_MAX characters (allocates: once, at a crash)."""
    text = type(exc).__name__
    try:
        message = str(exc)
    except Exception:
        message = ""
    if message:
        text = text + ": " + message
    where = _where(exc)
    if where:
        text = text + " @ " + where
    return text[:TEXT_MAX]


def _where(exc):
    """The innermost frame's 'file.py:line' of exc's traceback, or ''."""
    try:
        import io
        import sys

        tb = getattr(exc, "__traceback__", None)  # CPython: the innermost frame, no traceback module
        if tb is not None:
            while tb.tb_next is not None:
                tb = tb.tb_next
            return tb.tb_frame.f_code.co_filename.rsplit("/", 1)[-1] + ":" + str(tb.tb_lineno)
        buf = io.StringIO()
        sys.print_exception(exc, buf)  # MicroPython
        last = ""
        for line in buf.getvalue().split("\n"):
            line = line.strip()
            if line.startswith('File "'):
                last = line
        if not last:
            return ""
        name = last[6:last.index('"', 6)].rsplit("/", 1)[-1]
        k = last.index("line ") + 5
        j = k
        while j < len(last) and "0" <= last[j] <= "9":
            j += 1
        return name + ":" + last[k:j]
    except Exception:
        return ""


def print_traceback(exc):
    """exc's traceback on stderr, as MicroPython's sys.print_exception prints it (on CPython from the frames of
    exc.__traceback__); never raises."""
    try:
        import sys

        if hasattr(sys, "print_exception"):
            sys.print_exception(exc, sys.stderr)
            return
        lines = ["Traceback (most recent call last):"]
        tb = exc.__traceback__
        while tb is not None:
            code = tb.tb_frame.f_code
            lines.append('  File "' + code.co_filename + '", line ' + str(tb.tb_lineno) + ", in " + code.co_name)
            tb = tb.tb_next
        message = str(exc)
        lines.append(type(exc).__name__ + (": " + message if message else ""))
        sys.stderr.write("\n".join(lines) + "\n")
    except Exception:  # noqa: BLE001, S110 (a crash report that cannot be printed is not a second crash)
        pass
