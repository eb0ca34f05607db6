"""The shift report: parts, good, failed by cause, OEE and the median cycle time, from what
the production store persisted (PackML states entered, finished parts).

OEE = availability × performance × quality, the usual definitions:

- **availability**: run time (Execute, and the acting states that finish a running part:
  Holding, Suspending, Stopping) over the report's span (from ``since`` or the first recorded
  state, whichever is later, to ``until``), the planned production time being the whole span;
- **performance**: ideal cycle time × parts over the run time. The ideal cycle time is
  the caller's (a property of the line); without one the fastest 5 % of the span's own cycles
  stand in, and the report says so;
- **quality**: good parts over parts.

Only Production-mode parts count; times are seconds, stamps UTC ISO 8601.
"""

from __future__ import annotations

import statistics
from datetime import UTC, datetime
from typing import Any

from cell.failures import cause_category
from cell.production.store import ProductionStore

#: the states in which a part may be in production
RUN_STATES = ("Execute", "Holding", "Suspending", "Stopping")


def _t(stamp: str) -> datetime:
    return datetime.fromisoformat(stamp)


def time_in_states(
    states: list[dict[str, Any]], since: datetime, until: datetime
) -> dict[str, float]:
    """Seconds spent in each state between ``since`` and ``until`` (the first state is the
    one in force at ``since``)."""
    spent: dict[str, float] = {}
    for this, nxt in zip(states, [*states[1:], None], strict=True):
        start = max(_t(this["at"]), since)
        end = min(_t(nxt["at"]) if nxt else until, until)
        if end > start:
            spent[this["state"]] = spent.get(this["state"], 0.0) + (end - start).total_seconds()
    return spent


def shift_report(store: ProductionStore, since: str | None = None, until: str | None = None,
                 ideal_cycle_s: float | None = None) -> dict[str, Any]:  # fmt: skip
    """The report as plain values (see the module doc)."""
    end = _t(until) if until else datetime.now(UTC)
    states = store.states_since(since)
    first = _t(states[0]["at"]) if states else end
    start = max(_t(since), first) if since else first
    parts = [p for p in store.parts_since(since) if p["mode"] == "Production"
             and _t(p["finished"]) <= end]  # fmt: skip
    good = sum(p["outcome"] == "success" for p in parts)
    failed: dict[str, int] = {}
    for p in parts:
        if p["outcome"] != "success":
            key = cause_category(p["cause"])
            failed[key] = failed.get(key, 0) + 1
    cycles = sorted(p["cycle_s"] for p in parts if p["cycle_s"] is not None)
    spent = time_in_states(states, start, end)
    span = max((end - start).total_seconds(), 0.0)
    execute = sum(spent.get(state, 0.0) for state in RUN_STATES)
    ideal_source = "given"
    if ideal_cycle_s is None and cycles:
        ideal_cycle_s = cycles[int(0.05 * (len(cycles) - 1))]
        ideal_source = "the fastest 5 % of this span's cycles (pass --ideal-cycle-s)"
    availability = execute / span if span > 0 else None
    performance = (ideal_cycle_s * len(parts) / execute if execute > 0 and ideal_cycle_s
                   else None)  # fmt: skip
    quality = good / len(parts) if parts else None
    factors = (availability, performance, quality)
    return {
        "since": start.isoformat(),
        "until": end.isoformat(),
        "span_s": span,
        "parts": len(parts),
        "good": good,
        "failed": len(parts) - good,
        "failed_by_cause": [
            {"cause": c, "parts": n} for c, n in sorted(failed.items(), key=lambda kv: -kv[1])
        ],  # fmt: skip
        "time_in_state_s": dict(sorted(spent.items(), key=lambda kv: -kv[1])),
        "run_time_s": execute,
        "median_cycle_s": statistics.median(cycles) if cycles else None,
        "ideal_cycle_s": ideal_cycle_s,
        "ideal_cycle_source": ideal_source if ideal_cycle_s else "none: no cycles",
        "availability": availability,
        "performance": performance,  # above 1: the ideal cycle time given is too slow
        "quality": quality,
        "oee": None if None in factors else availability * performance * quality,
    }
