"""The one error shape of the whole project: a ``field`` at fault and a ``message``.

Every layer raises a :class:`FieldError` (or a subclass) for bad input: the image decoders, the
request options, the pipeline, the HTTP layer (which adds a status) and the Python client (which
carries the server's status). The HTTP layer answers ``{"error": {"field", "message"}}`` with
:attr:`FieldError.status`.
"""

from __future__ import annotations

import math


class FieldError(ValueError):
    """Bad input. ``field``: the request field at fault as a dotted path (``"depth"``, ``"options.fx"``),
    None when not about one field. ``status``: the HTTP status it maps to (422 unless a subclass or the
    caller says otherwise)."""

    status: int = 422

    def __init__(self, field: str | None, message: str, status: int | None = None):
        super().__init__(f"{field}: {message}" if field else message)
        self.field = field
        self.message = message
        if status is not None:
            self.status = status

    def __reduce__(self):
        # Pickled with its attributes, whatever a subclass's constructor takes (errors of the perceive processes).
        return _rebuilt, (type(self), str(self), self.__dict__)


def _rebuilt(cls: type[FieldError], text: str, attributes: dict) -> FieldError:
    error = cls.__new__(cls)
    Exception.__init__(error, text)
    error.__dict__.update(attributes)
    return error


class TooLargeError(FieldError):
    """An input over a configured size limit (body, pixels): HTTP 413."""

    status = 413


class OverloadedError(FieldError):
    """The service refuses work for now (queue full, deadline passed, shutting down): HTTP 503.
    ``retry_after_s``: seconds after which a retry may succeed (the ``Retry-After`` header)."""

    status = 503

    def __init__(self, message: str, retry_after_s: float = 1.0):
        super().__init__(None, message)
        self.retry_after_s = retry_after_s

    def retry_headers(self) -> dict[str, str]:
        """``Retry-After`` (whole seconds, at least 1, rounded up: HTTP's unit) and ``Retry-After-Ms`` (the wait
        in milliseconds, as Azure's and OpenAI's services send it, for clients that can wait less than a second
        or between whole seconds)."""
        return {
            "Retry-After": str(max(1, math.ceil(self.retry_after_s))),
            "Retry-After-Ms": str(max(1, round(self.retry_after_s * 1000))),
        }
