"""Entry point in SIL: `micropython -m firmware_py --config FILE` (or `python -m firmware_py ...`).
On a board, main.py calls firmware_py.boot.run()."""

import sys

from firmware_py.boot import run


def main(argv):
    config = None
    max_cycles = -1
    k = 1
    while k < len(argv):
        if argv[k] == "--config" and k + 1 < len(argv):
            config = argv[k + 1]
            k += 2
        elif argv[k] == "--max-cycles" and k + 1 < len(argv):
            max_cycles = int(argv[k + 1])
            k += 2
        else:
            print("usage: firmware_py --config FILE [--max-cycles N]")
            return 2
    if config is None:
        print("usage: firmware_py --config FILE [--max-cycles N]")
        return 2
    return run(config, max_cycles)


sys.exit(main(sys.argv))
