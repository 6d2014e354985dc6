"""The project's exception tree. Every message says what was wrong and where."""

from __future__ import annotations


class OF2Error(Exception):
    """Base of every error this project raises on purpose."""


class InvalidMessage(OF2Error):
    """A payload that crossed the bus failed validation.

    ``msg_type`` names the expected message type, ``reason`` says what was wrong.
    """

    def __init__(self, msg_type: str, reason: str):
        self.msg_type = msg_type
        self.reason = reason
        super().__init__(f"invalid {msg_type}: {reason}")


class ServiceUnavailable(OF2Error):
    """A service needed for the request is not reachable on the bus."""


class WireMismatch(OF2Error):
    """A service speaks another version of the wire contract (``of2.wire.VERSION``) than this
    process: their messages would not be understood. Run one version of of2 everywhere."""


class ControlError(OF2Error):
    """A service answered a control request with an error."""


class ServiceBusy(ControlError):
    """A service refused a request because it is serving someone else's trial.

    Not a fault of the running trial, nor bad input: services do not count it as a
    rejected message (:meth:`of2.service.Service._reject_control`)."""


class TrialFailed(OF2Error):
    """A trial ran but lost data, saw rejected input or a fault.

    ``path`` is the recording the trial left (finished and marked, or partial), when there is one.
    """

    def __init__(self, message: str, path: str | None = None):
        super().__init__(message)
        self.path = path


class RecordingError(OF2Error):
    """A file is not an MCAP recording written by this project, or is damaged."""
