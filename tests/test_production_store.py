"""The production database: jobs and parts survive a reopen, a part a crash left running is
settled from the log index, counters come from the rows."""

from __future__ import annotations

import pytest

from cell.production.store import ProductionStore, StoreError


def _result(outcome: str, cause: str = "inserted", kind: str = "", log: str = "a.mcap") -> dict:
    error = {"trans_mm": 0.05, "rot_deg": 0.1}
    return {"outcome": outcome, "cause": cause, "failure_kind": kind, "estimate": {"x_mm": 1.0},
            "error": error, "cycle_s": 1.25, "log": f"/x/{log}"}  # fmt: skip


def test_jobs_parts_and_counters_survive_reopening(tmp_path):
    db = tmp_path / "p.sqlite"
    store = ProductionStore(db)
    job = store.add_job("usb_c", 3)
    store.begin_part(job, "r1", "Production")
    store.finish_part("r1", _result("success"))
    store.begin_part(store.job(job.id), "r2", "Production")
    store.finish_part("r2", _result("failed", "stiffness_insert: force limit: Fz 23.4 N > 20 N",
                                    "force_limit", "b.mcap"))  # fmt: skip
    store.close()
    again = ProductionStore(db)
    assert again.job(job.id).done == 2 and again.job(job.id).remaining == 1
    c = again.counters()
    assert (c["produced"], c["good"], c["failed"]) == (2, 1, 1)
    assert c["failed_by_kind"] == {"force_limit": 1}
    assert c["failed_by_cause"] == {"stiffness_insert: force limit": 1}
    newest = again.results(5)
    assert [r["run_id"] for r in newest] == ["r2", "r1"]
    assert newest[0]["log"] == "b.mcap" and newest[0]["error"] == {"trans_mm": 0.05, "rot_deg": 0.1}


def test_a_part_left_running_is_finished_from_the_index_or_marked_interrupted(tmp_path):
    store = ProductionStore(tmp_path / "p.sqlite")
    job = store.add_job("usb_c", 5)
    store.begin_part(job, "logged", "Production")
    store.begin_part(job, "lost", "Production")
    finished, interrupted = store.reconcile(
        {"logged": {"outcome": "success", "cause": "inserted", "file": "logged.mcap"}}
    )
    assert (finished, interrupted) == (1, 1)
    assert store.job(job.id).done == 1  # the interrupted part is redone
    assert store.results(5)[0]["log"] == "logged.mcap"


def test_the_next_job_is_one_left_running_before_the_oldest_stored(tmp_path):
    store = ProductionStore(tmp_path / "p.sqlite")
    first, second = store.add_job("usb_c", 2), store.add_job("lightning", 2)
    assert store.next_job().id == first.id
    store.set_job_state(second.id, "running")
    assert store.next_job().id == second.id
    store.set_job_state(second.id, "ended")
    assert store.next_job().id == first.id


@pytest.mark.parametrize("quantity", [0, -3, 2.5, True, 10**7])
def test_an_absurd_quantity_is_refused(tmp_path, quantity):
    store = ProductionStore(tmp_path / "p.sqlite")
    with pytest.raises(StoreError, match="quantity"):
        store.add_job("usb_c", quantity)


def test_a_file_that_is_not_a_database_is_refused_by_name(tmp_path):
    bad = tmp_path / "p.sqlite"
    bad.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(StoreError, match="p.sqlite: not a usable production database"):
        ProductionStore(bad)


def test_the_shift_report_computes_oee_from_states_and_parts(tmp_path):
    from datetime import UTC, datetime, timedelta

    from cell.production.shift import shift_report

    store = ProductionStore(tmp_path / "p.sqlite")
    t0 = datetime.now(UTC) - timedelta(seconds=119)
    for offset, state in [(0, "Stopped"), (10, "Execute"), (70, "Held"), (80, "Execute"),
                          (110, "Complete")]:  # fmt: skip
        store.record_state(state, "Production", at=(t0 + timedelta(seconds=offset)).isoformat())
    job = store.add_job("usb_c", 9)
    for i in range(9):
        run = f"r{i}"
        store.begin_part(store.job(job.id), run, "Production")
        outcome = "failed" if i == 4 else "success"
        store.finish_part(run, {**_result(outcome, "estimate: confidence 0.41 below 0.6"),
                                "cycle_s": 10.0})  # fmt: skip
    until = (t0 + timedelta(seconds=120)).isoformat()
    report = shift_report(store, since=t0.isoformat(), until=until, ideal_cycle_s=9.0)
    assert report["parts"] == 9 and report["good"] == 8
    assert report["failed_by_cause"] == [{"cause": "estimate: confidence # below #", "parts": 1}]
    assert report["time_in_state_s"]["Execute"] == pytest.approx(90.0)
    assert report["availability"] == pytest.approx(90 / 120)
    assert report["performance"] == pytest.approx(9 * 9.0 / 90)
    assert report["quality"] == pytest.approx(8 / 9)
    assert report["oee"] == pytest.approx(0.75 * 0.9 * 8 / 9)
    assert report["median_cycle_s"] == 10.0
    # without an ideal cycle time the fastest cycles stand in, and the report says so
    assert (
        "fastest 5 %"
        in shift_report(store, since=t0.isoformat(), until=until)["ideal_cycle_source"]
    )


def test_a_part_whose_cycle_raised_is_interrupted_and_redone(tmp_path):
    store = ProductionStore(tmp_path / "p.sqlite")
    job = store.add_job("usb_c", 2)
    assert store.begin_part(job, "r1", "Production") == 1
    store.interrupt_part("r1")
    assert store.job(job.id).done == 0 and store.results() == []
    assert store.begin_part(store.job(job.id), "r2", "Production") == 1  # the same part again
    with pytest.raises(StoreError, match="run id r2 is taken"):
        store.begin_part(store.job(job.id), "r2", "Production")


def test_every_command_is_kept_with_who_gave_it_and_what_came_of_it(tmp_path):
    from cell.production.packml import Command, CommandRefused
    from cell.production.service import ProductionService

    store = ProductionStore(tmp_path / "p.sqlite")
    service = ProductionService("sim", store, tmp_path / "logs")  # not started: no worker
    service.command(Command.RESET, "alice (operator)")
    with pytest.raises(CommandRefused):
        service.command(Command.CLEAR, "bob (operator)")
    kept = [(c["who"], c["command"], c["result"]) for c in store.commands()]
    assert kept[1] == ("alice (operator)", "Reset", "Resetting")
    assert kept[0][:2] == ("bob (operator)", "Clear") and kept[0][2].startswith("refused: Clear")
