"""A secure OPC UA endpoint: Basic256Sha256 sign-and-encrypt only, user name and password
required (anonymous refused), viewers may read and subscribe, operators may also call.

The server's certificate and key are generated into ``cert_dir`` on first use (self-signed,
one year, the host name in its alternative names) and reused after; a client must trust it.
"""

from __future__ import annotations

import socket
from pathlib import Path

from asyncua import ua
from asyncua.crypto.permission_rules import PermissionRuleset, UserRole
from asyncua.crypto.permission_rules import User as UaUser
from asyncua.server.user_managers import UserManager

from cell.production.opcua_server import CALLER
from cell.production.users import Users

#: requests a viewer may not make: calling methods, writing values, changing the nodes
_COMMANDING = {
    ua.NodeId(ua.ObjectIds.CallRequest_Encoding_DefaultBinary),
    ua.NodeId(ua.ObjectIds.WriteRequest_Encoding_DefaultBinary),
    ua.NodeId(ua.ObjectIds.AddNodesRequest_Encoding_DefaultBinary),
    ua.NodeId(ua.ObjectIds.DeleteNodesRequest_Encoding_DefaultBinary),
    ua.NodeId(ua.ObjectIds.AddReferencesRequest_Encoding_DefaultBinary),
    ua.NodeId(ua.ObjectIds.DeleteReferencesRequest_Encoding_DefaultBinary),
}


class _FileUserManager(UserManager):
    def __init__(self, users: Users):
        self.users = users

    def get_user(self, iserver, username=None, password=None, certificate=None):
        user = self.users.authenticate(username, password)
        return None if user is None else UaUser(role=UserRole.User, name=user.name)


class _Roles(PermissionRuleset):
    """Viewers read, operators command; the caller's name is kept for the command log."""

    def __init__(self, users: Users):
        self.users = users

    def check_validity(self, user, action_type, body) -> bool:
        name = getattr(user, "name", None)
        role = self.users.role_of(name) if name else None
        if role is None:
            return False
        CALLER.set(f"{name} ({role})")
        return role == "operator" or action_type not in _COMMANDING


class Security:
    """What a secure endpoint needs: the users file and the certificate folder."""

    def __init__(self, users_file: str | Path, cert_dir: str | Path):
        self.users = Users(users_file)
        self.cert_dir = Path(cert_dir)

    def user_manager(self) -> UserManager:
        return _FileUserManager(self.users)

    async def apply(self, server) -> None:
        from asyncua.crypto.cert_gen import setup_self_signed_certificate
        from cryptography.x509.oid import ExtendedKeyUsageOID

        self.cert_dir.mkdir(parents=True, exist_ok=True)
        key, cert = self.cert_dir / "server-key.pem", self.cert_dir / "server-cert.der"
        host = socket.gethostname()
        await setup_self_signed_certificate(
            key, cert, "urn:touch2insert:cell:server", host,
            [ExtendedKeyUsageOID.CLIENT_AUTH, ExtendedKeyUsageOID.SERVER_AUTH],
            {"countryName": "DE", "organizationName": "touch2insert", "commonName": host},
        )  # fmt: skip
        await server.set_application_uri("urn:touch2insert:cell:server")
        await server.load_certificate(str(cert))
        await server.load_private_key(str(key))
        server.set_security_policy(
            [ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt],
            permission_ruleset=_Roles(self.users),
        )
        server.set_security_IDs(["Username"])
