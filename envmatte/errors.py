"""The project's one exception hierarchy.

Every error a technician can meet derives from :class:`EnvMatteError`, and its
message says what to check or do next. Lower-level errors (``OSError``,
``zipfile.BadZipFile``, ``ValueError`` from numpy...) are translated at the
boundary with ``raise ... from exc`` so callers catch these classes only::

    EnvMatteError
    ├── UsageError              a bad argument or option value
    ├── PatternError            an unknown or inconsistent pattern sequence
    ├── FileFormatError         a file that cannot be read as what it claims
    │   ├── MatteFormatError    an environment-matte file (.npz)
    │   ├── SessionFormatError  a session directory or its manifest
    │   │   └── MissingFrameError   a frame the manifest lists is absent
    │   └── ImageReadError      an image file (PNG, TIFF, JPEG)
    ├── ExtractionError         photographs that cannot yield a matte
    ├── RegistrationError       photographs that cannot be mapped to a texture
    │   └── RegistrationFormatError  a registration file (.zip); also a FileFormatError
    ├── SimulationError         an unknown scene or impossible virtual rig
    ├── ProfileError            a rig profile (YAML) that does not validate
    ├── CalibrationError        a calibration that does not fit this rig, or photographs that cannot make one
    ├── StorageError            a file cannot be written (disk full, permissions)
    ├── StateError              an illegal transition of the capture state machine
    ├── DaemonError             rigd cannot be reached, or refused a request
    │   ├── DaemonNotRunning    no daemon listens on the control socket
    │   ├── DaemonUntrusted     the socket is served by a user the client does not trust
    │   ├── DaemonRefused       the daemon turned the connection away (access, too many clients)
    │   ├── DaemonTimeout       no connection or no answer in time
    │   └── DaemonProtocolError the answer is not one JSON reply line
    └── DeviceError             a device failed; ``device`` names it
        ├── DeviceTimeout       it did not answer in time
        ├── FrameMismatch       a photograph shows another frame than asked, or is shifted
        ├── DevicesUnavailable  several devices failed to open; lists each
        └── DriverNotFound      no driver of that name is installed
"""

from __future__ import annotations


class EnvMatteError(Exception):
    """Base class of every error this project raises on purpose."""


class UsageError(EnvMatteError):
    """An argument or option has a value the operation cannot use."""


class PatternError(EnvMatteError):
    """A pattern sequence is unknown, inconsistent or asks for the impossible."""


class FileFormatError(EnvMatteError):
    """A file exists but is not a valid instance of the format it claims."""


class MatteFormatError(FileFormatError):
    """An environment-matte file is corrupt, truncated or of another format."""


class SessionFormatError(FileFormatError):
    """A session directory or its manifest is incomplete or inconsistent."""


class MissingFrameError(SessionFormatError):
    """A frame listed in a session manifest is not on disk."""


class ImageReadError(FileFormatError):
    """An image file is missing, unreadable, or of an unexpected shape."""


class ExtractionError(EnvMatteError):
    """The photographs of a face cannot be turned into an environment matte."""


class RegistrationError(EnvMatteError):
    """Camera photographs of a face cannot be registered to its texture."""


class RegistrationFormatError(RegistrationError, FileFormatError):
    """A registration file is corrupt, truncated, oversized or of another format."""


class SimulationError(EnvMatteError):
    """The virtual rig was asked for a scene or set-up it cannot build."""


class ProfileError(EnvMatteError):
    """A rig profile is missing, malformed, or fails validation (file, line and field named)."""


class CalibrationError(EnvMatteError):
    """A calibration was made for another rig, or calibration photographs cannot yield one."""


class StorageError(EnvMatteError):
    """A file cannot be written: the disk is full, or the folder is not writable."""


class StateError(EnvMatteError):
    """The capture state machine was asked for a transition its table does not allow."""


class DaemonError(EnvMatteError):
    """rigd is not running, cannot be reached, or refused the request."""


class DaemonNotRunning(DaemonError):
    """No daemon listens on the control socket (no file, or nobody accepting)."""


class DaemonUntrusted(DaemonError):
    """The control socket is served by a user other than root, the client or the daemon's user."""


class DaemonRefused(DaemonError):
    """The daemon closed the connection with a refusal (not allowed, or too many clients)."""


class DaemonTimeout(DaemonError):
    """The daemon did not take the connection or did not answer in time."""


class DaemonProtocolError(DaemonError):
    """The daemon's answer is not a JSON reply line."""


class DeviceError(EnvMatteError):
    """A device failed. ``device`` is its name as the profile gives it."""

    def __init__(self, device: str, message: str) -> None:
        super().__init__(f"{device}: {message}")
        self.device = device
        self.reason = message


class DeviceTimeout(DeviceError):
    """A device did not answer within its timeout."""


class FrameMismatch(DeviceError):
    """A photograph does not show the frame it is filed under: stale, swapped, half redrawn or shifted."""


class DriverNotFound(DeviceError):
    """A profile names a driver that no installed package provides."""


class DevicesUnavailable(DeviceError):
    """Several devices failed to open; ``failures`` maps each name to its error."""

    def __init__(self, failures: dict[str, Exception]) -> None:
        lines = "\n".join(f"  {name}: {getattr(exc, 'reason', exc)}" for name, exc in failures.items())
        EnvMatteError.__init__(self, f"{len(failures)} device(s) could not be opened:\n{lines}")
        self.device = ", ".join(failures)
        self.failures = failures
