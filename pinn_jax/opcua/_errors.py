"""What a failed OPC UA call means to the service: a lost connection (retried with backoff)
or a refusal by the server (a configuration error, no retry helps)."""

from __future__ import annotations

import asyncio

_IO_ERRORS = (OSError, ConnectionError, asyncio.TimeoutError, EOFError)


_REFUSALS = ("BadUserAccessDenied", "BadIdentityTokenInvalid", "BadIdentityTokenRejected",
             "BadSecurityChecksFailed", "BadCertificateInvalid", "BadCertificateUntrusted",
             "BadSecurityPolicyRejected", "BadNoValidCertificates")


def is_io_error(err: BaseException) -> bool:
    """A lost or failing connection (retried), not a refusal."""
    from asyncua import ua

    return isinstance(err, (*_IO_ERRORS, ua.UaError)) and refusal(err) is None


def refusal(err: BaseException) -> str | None:
    """Why the server refused the session or an operation, when it did (a wrong user or
    password, a missing or untrusted certificate, no write permission); else None."""
    from asyncua import ua

    if isinstance(err, ua.UaStatusCodeError) and ua.StatusCode(err.code).name in _REFUSALS:
        return ua.StatusCode(err.code).name
    if isinstance(err, ua.UaError) and "No matching endpoints" in str(err):
        return "no endpoint with this security (a certificate is needed)"
    return None


def refused(endpoint: str, err: BaseException) -> ValueError:
    """The error of a refused connection or write, naming the reason; no retry helps."""
    return ValueError(f"opcua: {endpoint} refused the service: {refusal(err)} (check "
                      "opcua.security: certificate, user and password)")
