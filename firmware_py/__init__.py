"""crankfish firmware: MicroPython-compatible control loop, codecs and drivers for the robotic fish.

Importing the package first interns the string constants of the firmware's modules (gen/texts.py), then lets
that module go: a string constant that equals an interned name loads as that name, not as a str object on the
heap, so every module loaded after this one (boot and all it loads) takes less heap on the unix port and a board.
"""

__version__ = "0.1.0"


def _intern_texts():
    """Intern gen/texts.TEXTS (a str used as a name is interned), then drop that module and collect. Under
    MicroPython only: CPython (the host's tools, the firmware's CPython runtime) has no use for it."""
    import gc
    import sys

    if sys.implementation.name != "micropython":
        return
    from firmware_py.gen import texts

    for text in texts.TEXTS:
        hasattr(None, text)
    del texts
    sys.modules.pop("firmware_py.gen.texts", None)
    import firmware_py.gen

    if hasattr(firmware_py.gen, "texts"):
        delattr(firmware_py.gen, "texts")
    gc.collect()


_intern_texts()
