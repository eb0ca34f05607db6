"""A secure endpoint: Basic256Sha256 sign-and-encrypt with user names; viewers read, operators
command, anonymous and wrong passwords are refused; serving beyond loopback needs it."""

from __future__ import annotations

import asyncio

import pytest
from asyncua import ua

from cell.errors import CellError
from cell.production.serve import ServeOptions, check_exposure
from cell.production.users import Users, UsersError, add_user, hash_password, verify_password
from tests.plc import Plc, free_port


def test_passwords_are_stored_as_scrypt_hashes_that_verify_only_the_password(tmp_path):
    stored = hash_password("s3cret")
    assert stored.startswith("scrypt$") and "s3cret" not in stored
    assert verify_password("s3cret", stored) and not verify_password("s3cret!", stored)
    assert hash_password("s3cret") != stored  # salted
    path = tmp_path / "users.yaml"
    add_user(path, "alice", "operator", "pw-a")
    add_user(path, "bob", "viewer", "pw-b")
    users = Users(path)
    assert users.authenticate("alice", "pw-a").may_command
    assert not users.authenticate("bob", "pw-b").may_command
    assert users.authenticate("alice", "pw-b") is None and users.authenticate("eve", "x") is None


@pytest.mark.parametrize(
    "text, match",
    [("users: {a: {role: admin, password: 'scrypt$1'}}", "users.a.role: 'admin' is not one"),
     ("users: {a: {role: viewer, password: hunter2}}", "users.a.password: not a scrypt hash"),
     ("users: {a: {role: viewer}}", "users.a: expected exactly `role` and `password`"),
     ("[1, 2]", "expected `users:`")],
)  # fmt: skip
def test_a_bad_users_file_is_refused_naming_the_entry(tmp_path, text, match):
    path = tmp_path / "users.yaml"
    path.write_text(text)
    with pytest.raises(UsersError, match=match):
        Users(path)


def test_serving_anonymously_beyond_loopback_is_refused():
    with pytest.raises(CellError, match="beyond loopback needs --users FILE and --cert-dir"):
        check_exposure(ServeOptions("sim", endpoint="opc.tcp://0.0.0.0:4840"))
    with pytest.raises(CellError, match="is not opc.tcp://HOST:PORT"):
        check_exposure(ServeOptions("sim", endpoint="http://127.0.0.1:4840"))
    check_exposure(ServeOptions("sim", endpoint="opc.tcp://127.0.0.1:4840"))  # loopback: fine


def _client_security(folder, user: str | None, password: str | None):
    async def configure(client) -> None:
        from asyncua.crypto.cert_gen import setup_self_signed_certificate
        from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256
        from cryptography.x509.oid import ExtendedKeyUsageOID

        key, cert = folder / "plc-key.pem", folder / "plc-cert.der"
        await setup_self_signed_certificate(
            key, cert, "urn:touch2insert:test:plc", "localhost",
            [ExtendedKeyUsageOID.CLIENT_AUTH], {"commonName": "test plc"},
        )  # fmt: skip
        client.application_uri = "urn:touch2insert:test:plc"
        await client.set_security(SecurityPolicyBasic256Sha256, certificate=str(cert),
                                  private_key=str(key),
                                  mode=ua.MessageSecurityMode.SignAndEncrypt)  # fmt: skip
        if user is not None:
            client.set_user(user)
            client.set_password(password)

    return configure


async def _secure_session(service, endpoint: str, security, folder) -> dict:
    from cell.production.opcua_server import CellServer

    server = CellServer(service, endpoint, security)
    await server.start()
    seen: dict = {}
    try:
        async with Plc(endpoint, _client_security(folder, "bob", "pw-b")) as viewer:
            seen["viewer_reads"] = await viewer.read("Status/State")
            with pytest.raises(ua.UaStatusCodeError) as denied:
                await viewer.command("Reset")
            seen["viewer_call"] = denied.value.code
        async with Plc(endpoint, _client_security(folder, "alice", "pw-a")) as operator:
            seen["operator_call"] = await operator.command("Reset")
            await operator.wait_state("Idle", timeout_s=60)
            seen["last_command"] = await operator.read("Status/LastCommand")
        for user, password in ((None, None), ("alice", "wrong")):
            refused = Plc(endpoint, _client_security(folder, user, password))
            with pytest.raises(Exception) as exc:
                await refused.connect(deadline_s=0)
            seen.setdefault("refused", []).append(type(exc.value).__name__)
    finally:
        await server.stop()
    return seen


def test_viewers_read_operators_command_and_strangers_are_refused(tmp_path):
    from cell.production.opcua_security import Security
    from cell.production.service import ProductionService
    from cell.production.store import ProductionStore

    users = tmp_path / "users.yaml"
    add_user(users, "alice", "operator", "pw-a")
    add_user(users, "bob", "viewer", "pw-b")
    security = Security(users, tmp_path / "certs")
    store = ProductionStore(tmp_path / "state" / "production.sqlite")
    service = ProductionService("sim", store, tmp_path / "logs").start()
    try:
        endpoint = f"opc.tcp://127.0.0.1:{free_port()}"
        seen = asyncio.run(_secure_session(service, endpoint, security, tmp_path))
    finally:
        service.close()
    assert seen["viewer_reads"] == "Stopped"
    assert seen["viewer_call"] == ua.StatusCodes.BadUserAccessDenied
    assert seen["operator_call"] == "Resetting"
    assert seen["last_command"].startswith("Reset by alice (operator)")
    assert seen["refused"] == ["BadIdentityTokenRejected", "BadUserAccessDenied"], seen["refused"]
    assert (tmp_path / "certs" / "server-cert.der").exists()
