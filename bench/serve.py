"""`cell bench serve`: what serving over OPC UA costs.

One run, one recipe, one seed:

1. ``cell serve`` is started on the simulated cell (a subprocess, loopback, a free port);
2. **command-to-state latency**: ``rounds`` times Reset (Stopped → Resetting), Abort (Idle →
   Aborting) and Clear (Aborted → Clearing), each from the method call to the data-change
   notification of ``Status/State`` (a subscription publishing every 10 ms);
3. **parts per minute under serve**: a job of ``parts`` parts, from its first part's log start
   to its last part's log end (the index's stamps), RSS of the serving process after the
   first part and at the end;
4. **parts per minute with the operator's page open** (``page``): the same job again under
   ``cell serve --web``, with a headless Chromium showing the page (its event stream, images,
   overlay and plot updating with every part) the whole time; runs without and with the page
   alternate ``repeats`` times, and the page's cost is the median of each pair's difference
   (this machine's run-to-run noise is a few per cent);
5. **parts per minute under `cell run`**: the same recipe, seed and number of cycles, measured
   the same way from its index.

Parts per minute exclude start-up (imports, warm-up) on both sides, so the overhead is what
serving adds per part.
"""

from __future__ import annotations

import asyncio
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path
from typing import Any

from asyncua import Client

from bench.evaluation import Table
from cell.logs import index as logindex
from cell.production.opcua_server import NAMESPACE


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def parts_per_minute(log_dir: Path) -> tuple[int, float]:
    """(parts, parts per minute) of the logs indexed in ``log_dir``: from the first log's
    start to the last log's end."""
    entries = logindex.read(log_dir)
    if not entries:
        return 0, float("nan")
    start = min(datetime.fromisoformat(e["start"]) for e in entries)
    end = max(datetime.fromisoformat(e["end"]) for e in entries)
    return len(entries), 60.0 * len(entries) / max((end - start).total_seconds(), 1e-9)


class _StateWatch:
    """Data-change notifications of ``Status/State``, time-stamped on arrival."""

    def __init__(self) -> None:
        self.changes: list[tuple[float, str]] = []
        self.event = asyncio.Event()

    def datachange_notification(self, node, value, data) -> None:
        self.changes.append((time.perf_counter(), value))
        self.event.set()

    async def until(self, *states: str, after: float, timeout_s: float = 120.0) -> float:
        """Arrival time of the first notification of one of ``states`` after ``after`` (an
        acting state that ends within one publishing interval is reported as where it went)."""
        end = time.monotonic() + timeout_s
        while True:
            for t, value in self.changes:
                if t >= after and value in states:
                    return t
            if time.monotonic() > end:
                raise TimeoutError(f"state {states} not notified within {timeout_s:.0f} s")
            self.event.clear()
            try:
                await asyncio.wait_for(self.event.wait(), timeout=1.0)
            except TimeoutError:
                pass


async def _drive(endpoint: str, rounds: int, parts: int, recipe: str, pid: int,
                 on_idle=None) -> dict:  # fmt: skip
    """Latency rounds, then one job of ``parts``; ``on_idle`` is called once the cell is Idle
    and before the job starts (the page run opens its browser there)."""
    import logging

    logging.getLogger("asyncua").setLevel(logging.ERROR)  # session-timeout notices
    client = Client(endpoint, timeout=60, watchdog_intervall=60)  # probe as patient as a request
    deadline = time.monotonic() + 180
    while True:
        try:
            await client.connect()
            break
        except (OSError, TimeoutError):
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.5)
    try:
        ns = await client.get_namespace_index(NAMESPACE)
        cell = await client.nodes.objects.get_child(f"{ns}:Cell")
        state = await cell.get_child([f"{ns}:Status", f"{ns}:State"])
        processed = await cell.get_child([f"{ns}:Admin", f"{ns}:ProdProcessedCount"])
        watch = _StateWatch()
        sub = await client.create_subscription(10, watch)
        await sub.subscribe_data_change(state)
        latencies: list[float] = []
        for _ in range(rounds):
            for command, acting, rest in (("Reset", "Resetting", "Idle"),
                                          ("Abort", "Aborting", "Aborted"),
                                          ("Clear", "Clearing", "Stopped")):  # fmt: skip
                t0 = time.perf_counter()
                await cell.call_method(f"{ns}:{command}")
                latencies.append(await watch.until(acting, rest, after=t0) - t0)
                await watch.until(rest, after=t0)
        job = await cell.call_method(f"{ns}:StoreJob", recipe, _int32(parts))
        t0 = time.perf_counter()
        await cell.call_method(f"{ns}:Reset")
        await watch.until("Idle", after=t0)
        if on_idle is not None:
            await asyncio.get_running_loop().run_in_executor(None, on_idle)
        await cell.call_method(f"{ns}:StartJob", _int32(job))
        rss_first = None
        while True:
            done = await processed.read_value()
            if rss_first is None and done >= 1:
                rss_first = _rss_mb(pid)
            if await state.read_value() == "Complete":
                break
            await asyncio.sleep(0.2)
        return {"latencies_s": latencies, "rss_first_mb": rss_first, "rss_end_mb": _rss_mb(pid)}
    finally:
        await client.disconnect()


def _int32(value: int):
    from asyncua import ua

    return ua.Variant(value, ua.VariantType.Int32)


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q * (len(ordered) - 1))))]


def _serve_job(folder: Path, tag: str, recipe: str, parts: int, rounds: int, seed: int,
               cell: str, page: bool) -> tuple[dict, tuple[int, float]]:  # fmt: skip
    """One `cell serve` process in ``folder/tag``: the rounds and the job; with ``page``, served
    with ``--web`` and watched by a headless Chromium from Idle to the end."""
    endpoint = f"opc.tcp://127.0.0.1:{_free_port()}"
    logs, web = folder / f"{tag}-logs", _free_port()
    extra = ["--web", f"127.0.0.1:{web}"] if page else []
    proc = subprocess.Popen(
        [sys.executable, "-m", "cell.cli", "serve", "--cell", cell, "--endpoint", endpoint,
         "--state-dir", str(folder / f"{tag}-state"), "--log-dir", str(logs),
         "--seed", str(seed), *extra],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    browsers: list = []

    def open_page() -> None:
        from bench.browser import Browser, OperatorPage

        browser = Browser(folder / f"{tag}-profile")
        browsers.append(browser)
        OperatorPage(browser, f"http://127.0.0.1:{web}/").open()
        browser.wait("document.body.dataset.state === 'Idle'", "the page shows the cell")

    try:
        driven = asyncio.run(_drive(endpoint, rounds, parts, recipe, proc.pid,
                                    open_page if page else None))  # fmt: skip
        if browsers:  # the page shows the last part within its event interval
            browsers[0].wait(f"Number(document.body.dataset.produced) >= {parts}",
                             "the page shows every part", 30)  # fmt: skip
            driven["page_produced"] = browsers[0].js("Number(document.body.dataset.produced)")
    finally:
        for browser in browsers:
            browser.close()
        proc.terminate()
        _, errors = proc.communicate(timeout=120)
    if proc.returncode != 0:
        raise RuntimeError(f"cell serve exited {proc.returncode}: {errors[-2000:]}")
    return driven, parts_per_minute(logs)


def _rows(driven: dict, served_n: int, served: list[float], run_n: int, run_ppm: float,
          paged: list[float] | None, costs: list[float]) -> list[dict[str, Any]]:  # fmt: skip
    """The table's rows: latency, parts per minute (served, run, with the page), memory."""
    served_ppm = statistics.median(served)
    lat = driven["latencies_s"]
    rows: list[dict[str, Any]] = [
        {"measure": "command → state (OPC UA, notified)", "n": len(lat),
         "median": statistics.median(lat) * 1e3, "p95": _percentile(lat, 0.95) * 1e3,
         "unit": "ms"},
        {"measure": "parts per minute, cell serve", "n": served_n * len(served),
         "median": served_ppm, "p95": None, "unit": "parts/min"},
        {"measure": "parts per minute, cell run", "n": run_n, "median": run_ppm, "p95": None,
         "unit": "parts/min"},
        {"measure": "serving overhead", "n": served_n,
         "median": 100.0 * (run_ppm - served_ppm) / run_ppm, "p95": None, "unit": "%"},
    ]  # fmt: skip
    if paged is not None:
        rows += [
            {"measure": "parts per minute, cell serve with the page open",
             "n": served_n * len(paged), "median": statistics.median(paged), "p95": None,
             "unit": "parts/min"},
            {"measure": "the open page's cost against cell serve (per pair)", "n": len(costs),
             "median": statistics.median(costs), "p95": max(costs), "unit": "%"},
        ]  # fmt: skip
    rows += [
        {"measure": "RSS of cell serve after part 1", "n": 1, "median": driven["rss_first_mb"],
         "p95": None, "unit": "MB"},
        {"measure": f"RSS of cell serve after part {served_n}", "n": 1,
         "median": driven["rss_end_mb"], "p95": None, "unit": "MB"},
    ]  # fmt: skip
    return rows


def bench_serve(recipe: str = "usb_c", parts: int = 50, rounds: int = 20, seed: int = 0,
                cell: str = "sim", page: bool = True, repeats: int = 3) -> Table:  # fmt: skip
    """Run the benchmark (module doc); one table row per measurement."""
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        served, paged, costs = [], [], []
        for i in range(repeats if page else 1):
            first = i == 0
            job, (served_n, ppm) = _serve_job(
                folder, f"serve{i}", recipe, parts, rounds if first else 0, seed, cell, False
            )
            if first:
                driven = job  # the latency rounds and memory are the first run's
            served.append(ppm)
            if page:
                shown, (paged_n, paged_ppm) = _serve_job(folder, f"page{i}", recipe, parts, 0,
                                                         seed, cell, page=True)  # fmt: skip
                if shown["page_produced"] != paged_n:
                    raise RuntimeError(f"the page showed {shown['page_produced']} parts "
                                       f"produced of {paged_n}")  # fmt: skip
                paged.append(paged_ppm)
                costs.append(100.0 * (ppm - paged_ppm) / ppm)
        run_logs = folder / "run-logs"
        subprocess.run(
            [sys.executable, "-m", "cell.cli", "run", recipe, "--cell", cell, "--cycles",
             str(parts), "--seed", str(seed), "--log-dir", str(run_logs)],
            check=False, capture_output=True,
        )  # fmt: skip
        run_n, run_ppm = parts_per_minute(run_logs)
    rows = _rows(driven, served_n, served, run_n, run_ppm, paged if page else None, costs)
    notes = [
        f"recipe {recipe}, seed {seed}, cell {cell}; {rounds} rounds of Reset, Abort, Clear",
        "parts per minute from the first log's start to the last log's end (start-up excluded)",
    ]
    if page:
        notes.append("the page: headless Chromium on `cell serve --web`, open from Idle to the "
                     f"job's end, the same job and seed; {repeats} alternating pairs, the "
                     "cost's p95 column is the worst pair")  # fmt: skip
    title = f"cell serve against cell run: {parts} parts"
    return Table(title, ["measure", "n", "median", "p95", "unit"], rows, notes)
