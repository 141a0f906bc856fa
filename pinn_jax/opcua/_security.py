"""Secure connections: Basic256Sha256 (Sign or SignAndEncrypt) with application certificates,
and username/password sessions.

The plant server offers only the secure endpoints when security is configured, checks each
user against a users file (``user:pbkdf2_sha256$iterations$salt$hash`` lines; passwords are
never stored in clear) and lets an anonymous session read but neither write nor call a
method.  The service reads its password from a file or an environment variable; it appears
in no log, historian row or summary.  ``make_certificates`` writes self-signed pairs
(``python -m pinn_jax.serve certs --out DIR``).
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import os
import secrets
from typing import Any, NamedTuple

MODES = ("SignAndEncrypt", "Sign")
"""Message security modes of Basic256Sha256."""

_ITERATIONS = 200_000
_APP_URI = {"server": "urn:pinn_jax:plant_server", "client": "urn:pinn_jax:serve"}


class Security(NamedTuple):
    """One end's security: ``mode`` (``MODES``), its own ``certificate`` and
    ``private_key`` (PEM or DER paths), the peer's certificate (``peer_certificate``: the
    server's, for a client; None: taken from the server's endpoint); the server's
    ``users_file``; the client's ``user`` and ``password`` (read by ``password_of``)."""

    mode: str = "SignAndEncrypt"
    certificate: str | None = None
    private_key: str | None = None
    peer_certificate: str | None = None
    users_file: str | None = None
    user: str | None = None
    password: str | None = None

    def __repr__(self) -> str:  # the password never reaches a log
        return (f"Security(mode={self.mode!r}, certificate={self.certificate!r}, "
                f"user={self.user!r}, password={'***' if self.password else None})")

    async def apply_server(self, server: Any) -> None:
        """Secure endpoints only, this end's certificate and key, the users file."""
        from asyncua import ua

        _check_files(self, ("certificate", "private_key", "users_file"))
        policy = {"SignAndEncrypt": ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt,
                  "Sign": ua.SecurityPolicyType.Basic256Sha256_Sign}
        server.set_security_policy([policy[m] for m in MODES], permission_ruleset=Ruleset())
        await server.set_application_uri(_APP_URI["server"])
        await server.load_certificate(self.certificate)
        await server.load_private_key(self.private_key)
        server.iserver.user_manager = Users(read_users(self.users_file))

    async def apply_client(self, client: Any) -> None:
        """Basic256Sha256 in ``mode`` with this end's certificate; the user and password."""
        from asyncua import ua
        from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

        _check_files(self, ("certificate", "private_key"))
        client.application_uri = _APP_URI["client"]
        await client.set_security(
            SecurityPolicyBasic256Sha256, self.certificate, self.private_key,
            server_certificate=self.peer_certificate,
            mode=getattr(ua.MessageSecurityMode, self.mode))
        if self.user is not None:
            client.set_user(self.user)
            client.set_password(self.password or "")


def _check_files(s: Security, keys: tuple[str, ...]) -> None:
    for k in keys:
        path = getattr(s, k)
        if path is None or not os.path.isfile(path):
            raise ValueError(f"config opcua.security.{k}={path!r}: no such file")


class Ruleset:
    """Users read, write and call; an anonymous session reads and browses only."""

    def __init__(self) -> None:
        from asyncua import ua
        from asyncua.crypto.permission_rules import USER_TYPES, UserRole

        user = {ua.NodeId(t) for t in USER_TYPES}
        denied = {ua.NodeId(ua.ObjectIds.WriteRequest_Encoding_DefaultBinary),
                  ua.NodeId(ua.ObjectIds.CallRequest_Encoding_DefaultBinary)}
        self.allowed = {UserRole.Admin: user, UserRole.User: user,
                        UserRole.Anonymous: user - denied}

    def check_validity(self, user: Any, action_type_id: Any, body: Any) -> bool:
        return action_type_id in self.allowed[user.role]


class Users:
    """The server's user manager: a user with the right password is a ``User``, no user name
    is ``Anonymous``, anything else is refused."""

    def __init__(self, users: dict[str, str]) -> None:
        self.users = users

    def get_user(self, iserver: Any, username: str | None = None, password: str | None = None,
                 certificate: Any = None) -> Any:
        from asyncua.crypto.permission_rules import User, UserRole

        if username is None:
            return User(role=UserRole.Anonymous)
        stored = self.users.get(username)
        if stored is None or password is None or not verify(password, stored):
            return None
        return User(role=UserRole.User, name=username)


def hash_password(password: str, salt: bytes | None = None) -> str:
    """``pbkdf2_sha256$iterations$salt$hash`` of ``password``."""
    salt = secrets.token_bytes(16) if salt is None else salt
    h = hashlib.pbkdf2_hmac("sha256", password.encode(), salt, _ITERATIONS)
    return "$".join(["pbkdf2_sha256", str(_ITERATIONS), base64.b64encode(salt).decode(),
                     base64.b64encode(h).decode()])


def verify(password: str, stored: str) -> bool:
    """Whether ``password`` matches the stored hash."""
    try:
        algo, it, salt, h = stored.split("$")
    except ValueError:
        return False
    if algo != "pbkdf2_sha256":
        return False
    got = hashlib.pbkdf2_hmac("sha256", password.encode(), base64.b64decode(salt), int(it))
    return hmac.compare_digest(got, base64.b64decode(h))


def read_users(path: str) -> dict[str, str]:
    """The users file: one ``user:hash`` per line (``hash_password``)."""
    users = {}
    with open(path) as f:
        for n, line in enumerate(f, 1):
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            if ":" not in line:
                raise ValueError(f"users file {path!r} line {n}: needs user:hash")
            name, h = line.split(":", 1)
            users[name] = h
    return users


def password_of(file: str | None, env: str | None) -> str | None:
    """The client's password from ``file`` (its first line) or the environment variable
    ``env``; ``ValueError`` naming the key when the one given is missing."""
    if file is not None:
        if not os.path.isfile(file):
            raise ValueError(f"config opcua.security.password_file={file!r}: no such file")
        with open(file) as f:
            return f.readline().rstrip("\n")
    if env is not None:
        if env not in os.environ:
            raise ValueError(f"config opcua.security.password_env={env!r}: not set")
        return os.environ[env]
    return None


def make_certificates(out_dir: str, host: str = "127.0.0.1") -> dict[str, str]:
    """Self-signed certificate and key pairs for the plant server and the service in
    ``out_dir`` (``server_cert.der``, ``server_key.pem``, ``client_cert.der``,
    ``client_key.pem``); their paths."""
    import ipaddress

    from asyncua.crypto.cert_gen import (
        dump_private_key_as_pem,
        generate_private_key,
        generate_self_signed_app_certificate,
    )
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization
    from cryptography.x509.oid import ExtendedKeyUsageOID

    os.makedirs(out_dir, exist_ok=True)
    out = {}
    for end, usage in (("server", ExtendedKeyUsageOID.SERVER_AUTH),
                       ("client", ExtendedKeyUsageOID.CLIENT_AUTH)):
        key = generate_private_key()
        alt: list[Any] = [x509.UniformResourceIdentifier(_APP_URI[end]), x509.DNSName(host)]
        try:
            alt.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            pass
        cert = generate_self_signed_app_certificate(key, f"pinn_jax {end}", {}, alt, [usage])
        paths = {f"{end}_cert": os.path.join(out_dir, f"{end}_cert.der"),
                 f"{end}_key": os.path.join(out_dir, f"{end}_key.pem")}
        with open(paths[f"{end}_cert"], "wb") as f:
            f.write(cert.public_bytes(serialization.Encoding.DER))
        fd = os.open(paths[f"{end}_key"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(dump_private_key_as_pem(key))
        out.update(paths)
    return out
