"""The SDK's errors: every one a FishError, so a script can catch them all."""

from __future__ import annotations


class FishError(Exception):
    """Base class of the SDK's errors."""


class LinkError(FishError):
    """A link that cannot be opened or has failed."""


class FishTimeoutError(FishError, TimeoutError):
    """A wait that ran out: no heartbeat, no acknowledgement, no answer."""


class SpecMismatchError(FishError):
    """The fish speaks another fishlink spec (its heartbeat's spec hash differs)."""


class CommandRejectedError(FishError):
    """The fish refused a command or a parameter request; `result`, `reason`, `detail` are its answer."""

    def __init__(self, what: str, result: str, reason: str, detail: str):
        super().__init__(f"{what}: {result} ({reason}): {detail}")
        self.what, self.result, self.reason, self.detail = what, result, reason, detail

    def __reduce__(self):  # it crosses process boundaries (campaign workers) whole
        return (type(self), (self.what, self.result, self.reason, self.detail))


class FishAuthError(FishError):
    """Signing: a frame from the fish with a bad signature or a replayed timestamp (not our fish, another key,
    or someone replaying it), a fish without a key when one was given, or a command to a keyed fish without one."""
