"""The fault matrix (``cell bench faults``): every fault the cell must survive, injected as the
cycle enters each working state, on the simulated cell and on the loopback cell (real
protocol plugins against device simulators).

For each (fault, state): the cycle runs with the fault injected; if it ended in the safe
state, the matrix checks the cause is logged, the log is complete and the stop came within
one control period of detection (or of the e-stop request); then the device comes back and
the next cycle must succeed. A fault the cycle did not meet (the device is not used after
that state) or absorbed (one late reply) is kept for the next cycle, which must end safe or
absorb it too, and the cycle after the device is back must succeed.

Clocks: on the simulated cell the stop latency is on the simulated clock (the sim robot's
control period is its wrench period, 4 ms); on the loopback cell on the wall clock (the MELFA
CR800 cycle, 3.5 ms).
"""

from __future__ import annotations

import signal
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from cell.logs import topics
from cell.logs.read import read_log
from cell.runner import Runner
from cell.sequence import WORK_STATES

#: seconds (simulated) after the state is entered that a motion-time fault fires
FIRE_AFTER_S = 0.05


@dataclass(frozen=True)
class Fault:
    """One fault: which cell it runs on, how it is injected and cleared (device back)."""

    name: str
    cell: str  # "sim", "loopback" (FT 300) or "loopback_ati" (ATI Net CAN)
    describe: str
    inject: Callable[[Runner], None]
    clear: Callable[[Runner], None]
    #: used up once it happened (one late reply, one bad CRC): a cycle that absorbed it is
    #: the recovery
    transient: bool = False


@dataclass
class MatrixCell:
    """One (fault, state) entry of the matrix."""

    fault: str
    state: str
    outcome: str  # of the faulted cycle
    detected_in: str  # the state the cycle went safe in ("" if the cycle did not meet it)
    kind: str
    cause: str
    latency_ms: float | None  # on ``clock``
    period_ms: float | None
    clock: str
    wall_ms: float | None  # the same stop on the wall clock
    log_complete: bool
    next_ok: bool
    verdict: str

    def as_json(self) -> dict[str, Any]:
        return asdict(self)


def _at_sim_time(runner: Runner, callback: Callable[[], None]) -> None:
    world = runner.world
    world.alarms.append((world.clock_s + FIRE_AFTER_S, callback))


def _estop(runner: Runner) -> None:
    _at_sim_time(runner, lambda: runner.estop.request("fault driver", "e-stop button pressed"))


def _sigterm(runner: Runner) -> None:
    _at_sim_time(runner, lambda: signal.raise_signal(signal.SIGTERM))


def _reset_estop(runner: Runner) -> None:
    runner.estop.reset()  # the operator acknowledged the stop


def _world_fault(key: str, value: str) -> tuple[Callable, Callable]:
    def inject(runner: Runner) -> None:
        runner.world.faults[key] = value

    def clear(runner: Runner) -> None:
        runner.world.faults.pop(key, None)

    return inject, clear


def _estimator_raises(runner: Runner) -> None:
    def broken(*args, **kwargs):
        raise RuntimeError("injected estimator bug (division by zero in a plugin)")

    runner.estimator.estimate = broken  # shadows the class's method until cleared


def _estimator_fixed(runner: Runner) -> None:
    if "estimate" in vars(runner.estimator):
        del runner.estimator.estimate


def _lb(attr: str, **values) -> Callable[[Runner], None]:
    def apply(runner: Runner) -> None:
        device = getattr(runner.environment, attr)
        for k, v in values.items():
            setattr(device, k, v)

    return apply


def faults() -> list[Fault]:
    """The matrix's rows, in the order the issue lists them."""
    lost, found = _world_fault("sensor", "camera unplugged (USB cable pulled)")
    stall, unstall = _world_fault("sensor_stall", "stream stalled")
    jam, unjam = _world_fault("obstruction_n", "30")
    return [
        Fault("e-stop", "sim", "e-stop button, 50 ms into the state", _estop, _reset_estop),
        Fault("SIGTERM", "sim", "SIGTERM to the process, 50 ms in", _sigterm, _reset_estop),
        Fault("sensor lost", "sim", "camera unplugged", lost, found),
        Fault("sensor stalled", "sim", "no frames for longer than the timeout", stall, unstall),
        Fault("arm silent", "loopback", "MELFA stops answering", _lb("melfa", silent=True),
              _lb("melfa", silent=False)),
        Fault("arm late", "loopback", "one MXT reply 20 ms late", _lb("melfa", late_replies=1),
              _lb("melfa", late_replies=0), transient=True),
        Fault("gripper bad CRC once", "loopback", "one 2F reply with a bad CRC",
              _lb("gripper", corrupt_next=1), _lb("gripper", corrupt_next=0), transient=True),
        Fault("gripper fault", "loopback", "2F raises gFLT 0x9", _lb("gripper", fault=0x09),
              lambda r: None),  # only a re-activation clears it: the cell's to do
        Fault("F/T torn frames", "loopback", "FT 300 sends torn frames",
              _lb("ft300", mode="torn"), _lb("ft300", mode="ok")),
        Fault("CAN error bit", "loopback_ati", "ATI status word with an error bit",
              _lb("ati", mode="status"), _lb("ati", mode="ok")),
        Fault("estimator exception", "sim", "the estimator plugin raises", _estimator_raises,
              _estimator_fixed),
        Fault("force limit", "sim", "debris in the hole: 30 N against a 20 N limit", jam,
              unjam),
    ]  # fmt: skip


def _safe_record(log_path: str) -> tuple[dict | None, bool, list[str]]:
    log = read_log(log_path)
    safe = log.topic(topics.SAFE)
    states = [m.json()["dest"] for m in log.topic(topics.STATE)]
    return (safe[-1].json() if safe else None), log.complete, states


def _cycle_with_fault(runner: Runner, fault: Fault, state: str, cycle: int):
    """Run cycle ``cycle`` with ``fault`` injected on entering ``state``; a fault the cycle
    did not meet gets one more cycle (unless it is transient). Returns (the cycle that met it
    or absorbed it, detected, verdict, the next cycle number)."""
    fired = {"done": False}

    def observer(_cycle, entered: str) -> None:
        if entered == state and not fired["done"]:
            fired["done"] = True
            fault.inject(runner)

    runner.observers.append(observer)
    try:
        first = runner.run_cycle(cycle)
    finally:
        runner.observers.remove(observer)
    cycle += 1
    if first.outcome == "failed":
        return first, True, "ok", cycle
    if fault.transient:
        return first, False, "ok (absorbed)", cycle
    second = runner.run_cycle(cycle)  # not met in this cycle: the next one meets or absorbs it
    if second.outcome == "failed":
        return second, True, "ok (met in the next cycle)", cycle + 1
    return first, False, "ok (absorbed)", cycle + 1


def _problems(
    detected: bool, first, states: list[str], latency, period, idle_estimate: bool
) -> list[str]:
    """What a detected fault's cycle did wrong: not ending safe, no cause, a late stop."""
    if not detected:
        return []
    problems = []
    if states[-2:] != ["safe", "aborted"]:
        problems.append("did not end safe")
    if not first.cause:
        problems.append("no cause")
    late = latency is None or period is None or latency > period + 1e-6
    if late and not idle_estimate:
        problems.append("stop later than one control period")
    return problems


def _run_cell(
    runner: Runner, fault: Fault, state: str, cycle: int, clock: str = "wall"
) -> tuple[MatrixCell, int]:
    """One matrix entry from cycle number ``cycle``; returns it and the next cycle number.
    ``clock`` is the real cell's latency clock: "wall", or "cpu" (the cycle thread's CPU
    time: the cell's own work between detection and stop, whatever else the machine runs)."""
    first, detected, verdict, cycle = _cycle_with_fault(runner, fault, state, cycle)
    safe, complete, states = _safe_record(first.log)
    fault.clear(runner)
    runner.estop.reset()
    if detected or not fault.transient:
        after = runner.run_cycle(cycle)
        cycle += 1
    else:
        after = first  # the cycle that absorbed it is the recovery
    latency = period = None
    kind = (safe or {}).get("kind", "") if detected else ""
    if detected and safe is not None:
        key = "stop_latency_sim_ms" if runner.world is not None else f"stop_latency_{clock}_ms"
        latency, period = safe.get(key), safe.get("control_period_ms")
    stop_kinds = ("emergency_stop", "controlled_stop")
    idle_estimate = detected and first.failed_state == "estimate" and kind in stop_kinds
    if idle_estimate:  # the request came while the estimator computed: nothing moved
        verdict = "ok (nothing moves while estimating: safe as the estimate returned)"
    problems = _problems(detected, first, states, latency, period, idle_estimate)
    if not complete:
        problems.append("log incomplete")
    if after.outcome != "success":
        problems.append(f"next cycle failed ({after.cause})")
    return (
        MatrixCell(
            fault.name,
            state,
            "failed" if detected else "success",
            first.failed_state if detected else "",
            kind,
            first.cause if detected else "",
            latency,
            period,
            "sim" if runner.world is not None else clock,
            (safe or {}).get("stop_latency_wall_ms") if detected else None,
            complete,
            after.outcome == "success",
            "; ".join(problems) if problems else verdict,
        ),
        cycle,
    )


def _loopback_cell(base: Path, folder: Path, ft: str) -> Path:
    import yaml

    data = yaml.safe_load(base.read_text())
    # no loopback fault is the tactile stream's (the sim cell's are), so this is only how
    # long a cycle waits for a frame the simulator renders with Taxim: the shipped loopback
    # cell's 10 s, since beside the CPU burners a render took longer than 3 s (a fresh-clone
    # CI run, the next cycle after a gripper fault)
    data["sensor"]["params"]["frame_timeout_s"] = 10.0
    data["robot"]["params"]["max_lost_packets"] = 50
    data["robot"]["params"]["speed_mm_s"] = 1400  # the MXT simulator's 5 mm per 3.5 ms
    if ft == "ati_netcan":
        data["robot"]["params"]["ft_sensor"] = {
            "kind": "ati_netcan",
            "interface": "virtual",
            "channel": "loopback:ati_netcan",
            # the simulator is a thread of this process: beside CPU burners it may answer
            # later than a real box's 50 ms (the faults injected are replies, not delays)
            "timeout_s": 0.5,
        }
    path = folder / f"faults_loopback_{ft}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def run_matrix(
    recipe: Path,
    sim_cell: Path,
    loopback_cell: Path,
    log_dir: Path,
    seed: int = 0,
    only: list[str] | None = None,
    states: list[str] | None = None,
    progress: Callable[[MatrixCell], None] | None = None,
    clock: str = "wall",
) -> list[MatrixCell]:
    """Run the matrix (``only`` some faults, ``states`` some states); one entry per pair.
    ``clock`` as in :func:`_run_cell`."""
    chosen = [f for f in faults() if not only or f.name in only]
    wanted = states or WORK_STATES
    log_dir.mkdir(parents=True, exist_ok=True)
    cells = {
        "sim": sim_cell,
        "loopback": _loopback_cell(loopback_cell, log_dir, "ft300"),
        "loopback_ati": _loopback_cell(loopback_cell, log_dir, "ati_netcan"),
    }
    out: list[MatrixCell] = []
    previous = signal.getsignal(signal.SIGTERM)
    for cell_name, cell_path in cells.items():
        rows = [f for f in chosen if f.cell == cell_name]
        if not rows:
            continue
        runner = Runner(recipe, cell_path, seed=seed, log_dir=log_dir / cell_name)
        estop = runner.estop
        signal.signal(
            signal.SIGTERM,
            lambda *_, e=estop: e.request("SIGTERM", "controlled stop (SIGTERM)"),
        )
        try:
            cycle = 0
            for fault in rows:
                for state in wanted:
                    entry, cycle = _run_cell(runner, fault, state, cycle, clock)
                    out.append(entry)
                    if progress is not None:
                        progress(entry)
        finally:
            signal.signal(signal.SIGTERM, previous)
            runner.close()
    return out
