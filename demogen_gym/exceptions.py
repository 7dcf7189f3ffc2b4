"""Exceptions raised by demogen-gym.

Every error a user can trigger with bad input derives from :class:`DemoGenError`, so a
caller can catch the whole family, while the specific types say what went wrong.
"""

from __future__ import annotations

__all__ = [
    "DemoGenError",
    "InvalidPoseError",
    "WorkspaceError",
    "UnknownObjectError",
    "DatasetError",
    "MissingKeyError",
    "MalformedDatasetError",
    "ChunkDigestError",
    "CheckpointError",
    "PolicySpecError",
    "DriverError",
    "SafetyError",
    "PlanningError",
    "GenerationError",
    "RenderingError",
    "OutputLockedError",
    "SelfOverwriteError",
    "ConfigError",
    "ProtocolError",
    "LayoutError",
]


class DemoGenError(Exception):
    """Base class of every error raised on purpose by this package."""


class InvalidPoseError(DemoGenError, ValueError):
    """A pose or quaternion is malformed (wrong shape, non-finite, zero norm)."""


class WorkspaceError(DemoGenError, ValueError):
    """An object pose lies outside the allowed range of a workspace."""


class UnknownObjectError(DemoGenError, ValueError):
    """An object name is not one of the task's ``object_names``."""


class DatasetError(DemoGenError):
    """A dataset on disk cannot be used."""


class MissingKeyError(DatasetError, KeyError):
    """A required key is absent from a dataset file."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable.
        return str(self.args[0]) if self.args else ""


class MalformedDatasetError(DatasetError, ValueError):
    """A dataset key is present but has the wrong shape, dtype or content."""


class ChunkDigestError(MalformedDatasetError):
    """A chunk is not the one committed at its position (moved, swapped or edited), or the digest manifest is damaged.

    The message names the file, the array and the chunk (or what is wrong with the manifest).
    """


class CheckpointError(DemoGenError, ValueError):
    """A file is not a usable DP3 checkpoint (missing, unreadable, wrong format or task)."""


class PolicySpecError(DemoGenError, ValueError):
    """A ``--policy`` string cannot be turned into a policy for the env."""


class DriverError(DemoGenError, RuntimeError):
    """The robot or camera driver failed (lost connection, fault, bad data, replay ended)."""


class SafetyError(DemoGenError, ValueError):
    """A commanded target was refused because it is outside the configured safe region."""


class PlanningError(DemoGenError, RuntimeError):
    """No collision-free motion was found."""


class GenerationError(DemoGenError, ValueError):
    """The source or the request cannot be turned into a generated demo."""


class RenderingError(DemoGenError, RuntimeError):
    """A camera rendered an impossible image (non-finite depth, or depth outside the camera's range)."""


class OutputLockedError(DemoGenError, RuntimeError):
    """An output is being written by another writer (its lock is held); the message names the holder's pid."""


class SelfOverwriteError(DemoGenError, ValueError):
    """A command's output is one of its inputs (same path, same file by another name, or one inside the other)."""


class ConfigError(GenerationError):
    """A configuration value is not allowed; the message names the key, the value and what is allowed."""


class ProtocolError(DemoGenError, ValueError):
    """An evaluation protocol's argument is not allowed (or the env lacks what it needs); the message names it."""


class LayoutError(DemoGenError, ValueError):
    """An action or proprio layout is malformed, or a vector does not fit it; the message names the part."""
