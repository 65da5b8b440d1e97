"""Modules loaded for rare work and forgotten after: imported, then dropped from sys.modules and from their
package, so the collector takes their code once the caller lets go (boot.ON_DEMAND lists them)."""


def load_once(name):
    """Module `name` (a dotted firmware_py name), imported and forgotten again."""
    import sys

    module = __import__(name, None, None, ("load_once",))  # a fromlist: the leaf module, not the package
    sys.modules.pop(name, None)
    package, _, leaf = name.rpartition(".")
    parent = sys.modules.get(package)
    if parent is not None and hasattr(parent, leaf):
        delattr(parent, leaf)
    return module
