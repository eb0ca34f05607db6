"""`cell serve` driven by a PLC over OPC UA: jobs of parts on the simulated cell, Hold and
Unhold midway, a second recipe without a restart, refusals as status codes."""

from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import sys

import pytest
from asyncua import ua

from cell.logs import index as logindex
from tests.plc import Plc, free_port


def _serve(tmp_path, port: int, *extra: str, cell: str = "sim") -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "cell.cli", "serve", "--cell", cell, "--endpoint",
         f"opc.tcp://127.0.0.1:{port}", "--state-dir", str(tmp_path / "state"), "--log-dir",
         str(tmp_path / "logs"), "--seed", "7", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip


def _stop(proc: subprocess.Popen) -> str:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        out, _ = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out


async def _reset_to_idle(plc: Plc) -> None:
    assert await plc.command("Reset") == "Resetting"
    await plc.wait_state("Idle")


async def _plc_session(endpoint: str) -> dict:
    seen: dict = {}
    async with Plc(endpoint) as plc:
        assert await plc.read("Status/State") == "Stopped"
        assert "usb_c" in await plc.read("Recipes/Available")
        # refusals are status codes, with the reason readable
        with pytest.raises(ua.UaStatusCodeError) as refused:
            await plc.command("Start")
        assert refused.value.code == ua.StatusCodes.BadInvalidState
        assert "Start is not allowed in Stopped" in await plc.read("Status/LastCommand")
        with pytest.raises(ua.UaStatusCodeError) as bad_job:
            await plc.store_job("no_such_connector", 3)
        assert bad_job.value.code == ua.StatusCodes.BadInvalidArgument

        job = await plc.store_job("usb_c", 20)
        await _reset_to_idle(plc)
        assert await plc.start_job(job) == "Starting"
        await plc.wait_state("Execute")
        await plc.wait_for("Admin/ProdProcessedCount", lambda n: n >= 5, "5 parts")
        assert await plc.command("Hold") == "Holding"
        await plc.wait_state("Held")
        held_at = await plc.read("Admin/ProdProcessedCount")
        await asyncio.sleep(3.0)  # a held cell produces nothing
        seen["held_parts"] = (held_at, await plc.read("Admin/ProdProcessedCount"))
        assert await plc.command("Unhold") == "Unholding"
        await plc.wait_state("Complete")
        seen["first"] = {
            "processed": await plc.read("Admin/ProdProcessedCount"),
            "good": await plc.read("Admin/ProdGoodCount"),
            "job": await plc.json("Jobs/Current"),
            "recent": await plc.json("Results/Recent"),
            "loaded": await plc.read("Recipes/Loaded"),
        }
        # another recipe, same server
        second = await plc.store_job("lightning", 3)
        await _reset_to_idle(plc)
        await plc.start_job(second)
        await plc.wait_state("Complete")
        seen["job_results"] = json.loads(
            await plc.call("JobResults", ua.Variant(job, ua.VariantType.Int32))
        )
        seen["second"] = {"job": await plc.json("Jobs/Current"),
                          "loaded": await plc.read("Recipes/Loaded"),
                          "last": await plc.json("Results/Last")}  # fmt: skip
    return seen


@pytest.mark.parametrize("cell_kind", ["sim", "loopback"])
def test_a_plc_runs_two_jobs_with_a_hold_midway(tmp_path, cell_kind):
    from tests.test_loopback_cell import loopback_cell

    cell = "sim" if cell_kind == "sim" else str(loopback_cell(tmp_path))
    port = free_port()
    proc = _serve(tmp_path, port, cell=cell)
    try:
        seen = asyncio.run(_plc_session(f"opc.tcp://127.0.0.1:{port}"))
    finally:
        output = _stop(proc)
    assert proc.returncode == 0, output
    held_before, held_after = seen["held_parts"]
    assert held_before == held_after and 5 <= held_before < 20
    first = seen["first"]
    assert first["job"]["done"] == 20 and first["job"]["state"] == "ended"
    assert first["processed"] == 20 and first["good"] >= 19 and first["loaded"] == "usb_c"
    assert len(first["recent"]) == 20 and {r["job_id"] for r in first["recent"]} == {1}
    assert all(r["error"]["trans_mm"] < 0.5 for r in first["recent"] if r["error"])
    by_job = seen["job_results"]
    assert by_job["job"]["id"] == 1 and [p["part"] for p in by_job["parts"]] == list(range(1, 21))
    second = seen["second"]
    assert second["job"]["recipe"] == "lightning" and second["job"]["done"] == 3
    assert second["loaded"] == "lightning" and second["last"]["job_id"] == 2
    # every part's log is in the index, each once
    entries = logindex.read(tmp_path / "logs")
    assert len(entries) == 23 and logindex.verify(tmp_path / "logs") == []
    # and the shift report reads the same parts back
    report = subprocess.run(
        [sys.executable, "-m", "cell.cli", "report", "shift", "--state-dir",
         str(tmp_path / "state"), "--json"], capture_output=True, text=True, check=True,
    )  # fmt: skip
    shift = json.loads(report.stdout)
    assert shift["parts"] == 23 and shift["good"] == sum(e["outcome"] == "success" for e in entries)
    assert 0 < shift["availability"] < 1 and shift["time_in_state_s"]["Held"] > 2.5
    assert 0 < shift["oee"] <= 1 and shift["median_cycle_s"] > 0


async def _device_killed_session(service, endpoint: str) -> dict:
    from cell.production.opcua_server import CellServer

    server = CellServer(service, endpoint)
    await server.start()
    seen: dict = {}
    try:
        async with Plc(endpoint) as plc:
            alarms: list[str] = []

            class Events:
                def event_notification(self, event) -> None:
                    alarms.append(event.Message.Text)

            sub = await plc.client.create_subscription(50, Events())
            await sub.subscribe_events(plc.cell)
            job = await plc.store_job("usb_c", 3)
            await _reset_to_idle(plc)
            await plc.start_job(job)
            await plc.wait_for("Status/State", lambda v: v in ("Aborted", "Complete"), "an end")
            seen["reason"] = await plc.read("Status/StopReason")
            seen["devices_at_abort"] = service.snapshot()["devices"]["roles"]
            seen["allowed"] = await plc.read("Status/AllowedCommands")
            await plc.wait_for("Status/State", lambda _v: bool(alarms), "the abort's event", 30)
            seen["alarms"] = list(alarms)
            assert await plc.command("Clear") == "Clearing"
            await plc.wait_state("Stopped")
            await _reset_to_idle(plc)  # the cell is opened again: the simulators are back
            assert await plc.command("Start") == "Starting"  # the interrupted job resumes
            await plc.wait_state("Complete")
            seen["job"] = await plc.json("Jobs/Current")
            seen["recent"] = await plc.json("Results/Recent")
            seen["defective"] = await plc.read("Admin/ProdDefectiveCount")
            seen["devices_at_end"] = service.snapshot()["devices"]["roles"]
    finally:
        await server.stop()
    return seen


def test_a_device_killed_during_execute_aborts_naming_it_and_clear_reset_recovers(tmp_path):
    from cell.production.service import ProductionService
    from cell.production.store import ProductionStore
    from tests.test_loopback_cell import loopback_cell

    store = ProductionStore(tmp_path / "state" / "production.sqlite")
    service = ProductionService(loopback_cell(tmp_path), store, tmp_path / "logs", seed=1)
    killed: list[int] = []

    def kill_ft_in_second_insertion(cycle: int, state: str) -> None:
        if cycle == 1 and state == "stiffness_insert" and not killed:
            killed.append(cycle)
            service.runner.environment.kill("ft300")

    service.cycle_observers.append(kill_ft_in_second_insertion)
    service.start()
    try:
        seen = asyncio.run(_device_killed_session(service, f"opc.tcp://127.0.0.1:{free_port()}"))
    finally:
        service.close()
    assert killed == [1]
    assert "FT 300" in seen["reason"] and "stiffness_insert" in seen["reason"], seen["reason"]
    assert seen["allowed"] == ["Clear"]
    assert len(seen["alarms"]) == 1 and "FT 300" in seen["alarms"][0], seen["alarms"]
    assert seen["job"]["done"] == 3 and seen["job"]["state"] == "ended"
    outcomes = [(r["part"], r["outcome"], r["failure_kind"]) for r in reversed(seen["recent"])]
    assert outcomes == [(1, "success", ""), (2, "failed", "device"), (3, "success", "")]
    assert seen["defective"] == 1
    # what the operator's page shows: the F/T sensor down (with why) at the abort, then back
    down_at_abort = [(r["role"], d["name"]) for r in seen["devices_at_abort"]
                     for d in r["devices"] if not d["ok"]]  # fmt: skip
    assert down_at_abort == [("robot", "ft_sensor")], seen["devices_at_abort"]
    assert all(r["ok"] for r in seen["devices_at_end"]), seen["devices_at_end"]


async def _start_job_and_wait(endpoint: str, parts: int, at_least: int) -> None:
    async with Plc(endpoint) as plc:
        job = await plc.store_job("usb_c", parts)
        await _reset_to_idle(plc)
        await plc.start_job(job)
        await plc.wait_for("Admin/ProdProcessedCount", lambda n: n >= at_least, "parts done")


async def _after_restart(endpoint: str) -> dict:
    async with Plc(endpoint) as plc:
        seen = {"state": await plc.read("Status/State"),
                "processed": await plc.read("Admin/ProdProcessedCount"),
                "job": await plc.json("Jobs/List")}  # fmt: skip
        await _reset_to_idle(plc)
        assert await plc.command("Start") == "Starting"
        await plc.wait_state("Complete")
        seen["finished"] = await plc.json("Jobs/Current")
        seen["processed_at_end"] = await plc.read("Admin/ProdProcessedCount")
    return seen


def test_a_sigkill_mid_job_loses_no_result_and_the_job_finishes_after_a_restart(tmp_path):
    port = free_port()
    endpoint = f"opc.tcp://127.0.0.1:{port}"
    proc = _serve(tmp_path, port)
    try:
        asyncio.run(_start_job_and_wait(endpoint, parts=8, at_least=3))
    finally:
        proc.kill()  # SIGKILL: no clean-up of any kind
        proc.communicate(timeout=60)
    indexed_at_kill = len(logindex.read(tmp_path / "logs"))
    proc = _serve(tmp_path, port)
    try:
        seen = asyncio.run(_after_restart(endpoint))
    finally:
        output = _stop(proc)
    assert proc.returncode == 0, output
    assert seen["state"] == "Stopped"  # a restarted machine waits for Reset
    assert seen["processed"] == indexed_at_kill >= 3  # the counters equal the logs indexed
    assert seen["job"][0]["state"] == "running"
    assert seen["finished"]["done"] == 8 and seen["finished"]["state"] == "ended"
    entries = logindex.read(tmp_path / "logs")
    assert seen["processed_at_end"] == len(entries) == 8
    assert len({e["run_id"] for e in entries}) == 8


def _start_in_process(service, recipe: str, quantity: int):
    """Store a job on a service in this process, Reset it to Idle and start the job."""
    from cell.production.packml import Command, State
    from tests.conftest import wait_until

    job = service.store_job(recipe, quantity)
    service.command(Command.RESET)
    wait_until(lambda: service.machine.current is State.IDLE, "Idle", 120)
    service.start_job(job.id)
    return job


def test_the_cell_holds_before_the_log_disk_fills_and_goes_on_once_there_is_room(tmp_path):
    from cell.production.packml import Command, State
    from cell.production.service import ProductionService
    from cell.production.store import ProductionStore
    from tests.conftest import wait_until

    free = {"bytes": 10**10}
    store = ProductionStore(tmp_path / "state" / "production.sqlite")
    service = ProductionService("sim", store, tmp_path / "logs", seed=2, min_free_mb=500,
                                free_bytes=lambda _path: free["bytes"])  # fmt: skip

    def fill_the_disk_after_part_2(cycle: int, state: str) -> None:
        if cycle == 1 and state == "done":
            free["bytes"] = 120 * 10**6

    service.cycle_observers.append(fill_the_disk_after_part_2)
    service.start()
    try:
        job = _start_in_process(service, "usb_c", 4)
        wait_until(lambda: service.machine.current is State.HELD, "held on low disk", 300)
        held = service.snapshot()
        free["bytes"] = 10**10  # space freed
        service.command(Command.UNHOLD)
        wait_until(lambda: service.machine.current is State.COMPLETE, "Complete", 300)
    finally:
        service.close()
    assert held["job"]["done"] == 2 and "low disk: 120 MB free" in held["stop_reason"]
    assert service.store.job(job.id).done == 4
    assert len(logindex.read(tmp_path / "logs")) == 4


def test_on_the_real_cell_a_device_that_is_not_there_aborts_the_start_naming_it(tmp_path):
    import yaml

    from cell.production.packml import State
    from cell.production.service import ProductionService
    from cell.production.store import ProductionStore
    from tests.conftest import ROOT, wait_until

    data = yaml.safe_load((ROOT / "recipes" / "cells" / "melfa_rv4frl.yaml").read_text())
    data["robot"]["params"]["host"] = "127.0.0.1"  # loopback only: nothing leaves the machine
    data["sensor"]["params"]["source"] = str(tmp_path / "no-camera-here")
    data["robot"]["params"]["gripper"]["port"] = "/dev/ttyUSB0"
    data["robot"]["params"]["ft_sensor"]["port"] = "/dev/ttyUSB1"
    cell = tmp_path / "my_cell.yaml"
    cell.write_text(yaml.safe_dump(data))
    store = ProductionStore(tmp_path / "state" / "production.sqlite")
    service = ProductionService(cell, store, tmp_path / "logs").start()
    try:
        job = _start_in_process(service, "usb_c", 2)
        wait_until(lambda: service.machine.current is State.ABORTED, "Aborted", 120)
    finally:
        service.close()
    assert service.stop_reason.startswith("Starting: GelSight source")
    assert "no-camera-here" in service.stop_reason
    assert store.job(job.id).done == 0
