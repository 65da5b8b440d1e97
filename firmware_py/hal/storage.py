"""Parameters as a small JSON file (host filesystem, or a board's flash), written atomically."""

import json
import os


class FileStorage:
    def __init__(self, config, default_path="crankfish_params.json"):
        self.path = config.get("params_file", default_path)

    def load(self):
        """The saved values, or None if there is no (readable) file."""
        try:
            with open(self.path) as f:
                return json.load(f)
        except (OSError, ValueError):
            return None

    def save(self, values):
        tmp = self.path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(values, f)
        os.rename(tmp, self.path)
