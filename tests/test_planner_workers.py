"""The optimiser in worker processes, and planned work that survives a restart.

The pool's tests run real jobs in real spawned workers and judge them by the kernel's
process table (`/proc/<pid>/stat`: who is whose child, who is still alive) and by the
program store's folder, which only the worker writes. The service's test restarts a
SIGKILLed cell on its state folder and counts the optimiser's calls on `P/events` from a
raw Zenoh subscriber that was listening before the service started.
"""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from plant_bridge.messages import decode_order
from plant_bridge.planner import Planner
from plant_bridge.planning_pool import PlanningPool, ProgramJob
from plant_bridge.program_store import ProgramStore
from tests.conftest import PREFIX, free_port, get_json, raw_session, start_service, stop_service, wait_ready
from tests.test_service import order
from twin.cell import load_cell
from twin.optimiser import program as program_module
from twin.optimiser.program import source_digest

CELL = load_cell()
REPO = Path(__file__).resolve().parent.parent
TWIN = Path(program_module.__file__).resolve().parent.parent


def _ppid(pid: int) -> int | None:
    """The parent of `pid` from the kernel (None: no such process)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return None
    return int(stat.rsplit(")", 1)[1].split()[1])


def _running(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _job(tmp: Path, size: float = 42, side: str = "right") -> ProgramJob:
    o = decode_order(json.dumps(order("W-1", shoe={"model": "oxford", "size_eu": size, "upper": "leather",
                                                   "colour": "black"})).encode())
    planner = Planner(CELL, ProgramStore(tmp / "programs"))
    return planner.job(o, side, planner.resolve_plan(o))


def _wait(cond, timeout: float, what: str) -> None:  # noqa: ANN001
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"{what} not within {timeout} s")


# ---------------------------------------------------------------------- the pool
def test_a_job_runs_in_a_child_process_and_the_worker_stores_its_program(tmp_path: Path) -> None:
    job = _job(tmp_path)
    parents: dict[int, int | None] = {}

    async def main() -> tuple[int, list[int]]:
        pool = PlanningPool(CELL, 1)
        try:
            [f.result(timeout=120) for f in pool.start()]
            workers = pool.pids()
            parents.update({p: _ppid(p) for p in workers})  # asked of the kernel while they live
            result = await pool.run(job)
        finally:
            pool.close()
        assert result.program is not None and result.program.modules, result.reason
        return result.pid, workers

    pid, workers = asyncio.run(main())
    assert pid != os.getpid() and pid in workers
    assert parents == {p: os.getpid() for p in workers}
    assert all(not _running(p) for p in workers)  # close terminated them
    stored = ProgramStore(tmp_path / "programs").get(job.key)  # written by the worker, read here
    assert stored is not None and stored.program.modules


def test_a_worker_killed_mid_job_is_replaced_and_the_job_retried(tmp_path: Path) -> None:
    job = _job(tmp_path)
    events: list[tuple[str, str, str]] = []

    async def main() -> None:
        pool = PlanningPool(CELL, 1, on_event=lambda *e: events.append(e))
        try:
            [f.result(timeout=120) for f in pool.start()]
            (victim,) = pool.pids()
            task = asyncio.ensure_future(pool.run(job))
            await asyncio.sleep(0.3)  # the job is being optimised (it takes about a second)
            assert not task.done()
            os.kill(victim, signal.SIGKILL)
            result = await task
            assert result.pid != victim and result.program is not None
            assert pool.replaced == 1 and pool.pids() and victim not in pool.pids()
        finally:
            pool.close()

    asyncio.run(main())
    assert [code for _, code, _ in events] == ["planner-worker-replaced"]
    assert ProgramStore(tmp_path / "programs").get(job.key) is not None


def test_a_cancelled_job_never_runs_and_close_does_not_wait_for_a_running_one(tmp_path: Path) -> None:
    first, second, third = _job(tmp_path, 42), _job(tmp_path, 43), _job(tmp_path, 44)
    store = ProgramStore(tmp_path / "programs")

    async def main() -> None:
        pool = PlanningPool(CELL, 1)
        try:
            [f.result(timeout=120) for f in pool.start()]
            a = asyncio.ensure_future(pool.run(first))
            b = asyncio.ensure_future(pool.run(second))
            await asyncio.sleep(0.2)
            b.cancel()  # queued behind `a` on the only worker
            await a
            c = asyncio.ensure_future(pool.run(third))
            await asyncio.sleep(0.3)  # `c` is being optimised
            workers = pool.pids()
        finally:
            pool.close()
        assert all(not _running(p) for p in workers)  # terminated, not waited for
        with pytest.raises(asyncio.CancelledError):
            await c
        with pytest.raises(asyncio.CancelledError):
            await b

    asyncio.run(main())
    assert store.get(first.key) is not None
    assert store.get(second.key) is None  # the cancelled job was never run
    assert store.get(third.key) is None  # the running job was cut off


def test_workers_exit_when_the_service_is_killed(tmp_path: Path) -> None:
    script = tmp_path / "owner.py"
    script.write_text(
        "import sys, time\n"
        "from twin.cell import load_cell\n"
        "from plant_bridge.planning_pool import PlanningPool\n"
        "if __name__ == '__main__':\n"
        "    pool = PlanningPool(load_cell(), 1)\n"
        "    [f.result(timeout=120) for f in pool.start()]\n"
        "    print(*pool.pids(), flush=True)\n"
        "    time.sleep(600)\n")
    proc = subprocess.Popen([sys.executable, str(script)], cwd=REPO, stdout=subprocess.PIPE, text=True)
    try:
        pids = [int(p) for p in proc.stdout.readline().split()]  # type: ignore[union-attr]
        assert pids and all(_ppid(p) == proc.pid for p in pids)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        _wait(lambda: not any(_running(p) for p in pids), 10.0, "the orphaned workers' exit")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


# ---------------------------------------------------------------------- the service
class Listener:
    """A raw Zenoh peer listening before the service starts: statuses and events, with their arrival times."""

    def __init__(self) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.session = raw_session(listen=[self.endpoint])
        self.lock = threading.Lock()
        self.events: list[tuple[float, dict]] = []
        self.states: dict[str, list[tuple[float, str]]] = {}
        self.workers: dict[int, int | None] = {}  # pid in an `optimised` event -> its parent then
        self.subs = [self.session.declare_subscriber(f"{PREFIX}/events", self._event),
                     self.session.declare_subscriber(f"{PREFIX}/orders/*/status", self._status)]

    def _event(self, sample) -> None:  # noqa: ANN001
        ev = json.loads(sample.payload.to_bytes())
        if ev.get("code") == "optimised":
            m = re.search(r"\(pid (\d+)\)", ev["message"])
            if m:
                pid = int(m.group(1))
                self.workers.setdefault(pid, _ppid(pid))
        with self.lock:
            self.events.append((time.monotonic(), ev))

    def _status(self, sample) -> None:  # noqa: ANN001
        st = json.loads(sample.payload.to_bytes())
        with self.lock:
            self.states.setdefault(st["order_id"], []).append((time.monotonic(), st["state"]))

    def codes(self, code: str) -> list[tuple[float, dict]]:
        with self.lock:
            return [(t, e) for t, e in self.events if e.get("code") == code]

    def planned_at(self, order_id: str) -> float | None:
        with self.lock:
            return next((t for t, s in self.states.get(order_id, []) if s == "planned"), None)

    def last_state(self, order_id: str) -> str | None:
        with self.lock:
            seen = self.states.get(order_id)
            return seen[-1][1] if seen else None

    def close(self) -> None:
        subs, self.subs = self.subs, []
        for s in subs:
            s.undeclare()
        if subs:
            self.session.close()


ORDERS = [(f"RST-{i}", 38 + i) for i in range(8)]  # eight sizes: sixteen programs, none shared
# Six hours of drying (72 s at time scale 300): the first pair is still drying when the last is planned (16
# programs on one worker, each run on the virtual controller and replayed in the twin: some 40-50 s here).
LONG_DRY_PLAN = """plan long-dry
  upper leather
  cream   sponge  amount=1.0ml  paths=toe
  dry     6h
  brush   hard    speed=500rpm  wax=filling  force=20N  paths=toe
end
"""


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_a_restarted_cell_reuses_its_programs_and_answers_at_once(tmp_path: Path) -> None:
    time_scale = 300.0
    sources = source_digest(TWIN)  # the code version programs are stored under
    port = free_port()
    first = Listener()
    svc = start_service(tmp_path, "--connect", first.endpoint, time_scale=time_scale, listen_port=port)
    second: Listener | None = None
    try:
        mes = raw_session(connect=[svc.endpoint])
        wait_ready(svc, mes, timeout=120)
        # a new cell measures both rollers with the photocell first: a new radius is a new key for every program
        # brushing with that roller (by design), so the orders go in once the radii are known
        _wait(lambda: len(first.codes("brush-measured")) >= 2, 120, "the start-up photocell measurements")
        t_put = time.monotonic()
        for oid, size in ORDERS:
            o = order(oid, shoe={"model": "oxford", "size_eu": size, "upper": "leather", "colour": "black"},
                      plan_text=LONG_DRY_PLAN)
            mes.put(f"{PREFIX}/mes/orders/{oid}", json.dumps(o).encode())
        _wait(lambda: all(first.planned_at(o) is not None for o, _ in ORDERS), 300, "every order planned")
        svc.proc.send_signal(signal.SIGKILL)
        svc.proc.wait()
        t_planning = max(first.planned_at(o) for o, _ in ORDERS) - t_put  # type: ignore[type-var]
        mes.close()
        unfinished = {o: first.last_state(o) for o, _ in ORDERS}
        assert set(unfinished.values()) <= {"planned", "in_progress"}, unfinished

        optimised = first.codes("optimised")
        assert len(optimised) == 2 * len(ORDERS), [e["message"] for _, e in optimised]
        assert first.workers and svc.proc.pid not in first.workers
        assert all(parent == svc.proc.pid for parent in first.workers.values()), first.workers  # its children
        assert len(ProgramStore(tmp_path / "state" / "programs").keys()) == 2 * len(ORDERS)
        _wait(lambda: not any(_running(p) for p in first.workers), 10.0, "the dead service's workers' exit")
        first.close()

        second = Listener()
        svc = start_service(tmp_path, "--connect", second.endpoint, time_scale=time_scale, listen_port=port)
        mes = raw_session(connect=[svc.endpoint])
        wait_ready(svc, mes, timeout=120)
        answered = {r["order_id"]: r["state"] for r in get_json(mes, f"{PREFIX}/orders/**", timeout=2.0)}
        assert set(answered) == {o for o, _ in ORDERS}, answered
        _wait(lambda: len(second.codes("program-reused")) >= 2 * len(ORDERS) or second.codes("optimised"), 60,
              "every program reused")
        assert second.codes("optimised") == [], (sources, source_digest(TWIN))
        (t_restored, _), = second.codes("restored")
        t_reuse = max(t for t, _ in second.codes("program-reused")) - t_restored
        print(f"16 programs: planned in {t_planning:.2f} s, reused after the restart in {t_reuse:.3f} s")
        assert t_reuse < 0.25 * t_planning, (t_reuse, t_planning)
        _wait(lambda: all(second.last_state(o) == "done" for o, _ in ORDERS), 400, "every order done")
        # nothing optimised again (in a shared checkout: unless someone changed the twin's sources meanwhile)
        assert second.codes("optimised") == [], (sources, source_digest(TWIN))
        mes.close()
    finally:
        if svc.alive():
            stop_service(svc, timeout=60)
        first.close()
        if second is not None:
            second.close()


@pytest.mark.slow
def test_sigterm_while_orders_plan_stops_the_workers_without_waiting(tmp_path: Path) -> None:
    listener = Listener()
    svc = start_service(tmp_path, "--connect", listener.endpoint, time_scale=100.0)
    try:
        mes = raw_session(connect=[svc.endpoint])
        wait_ready(svc, mes, timeout=120)
        for i, size in enumerate((39, 41, 43, 45)):  # the full classic-gloss: eight programs, seconds each
            o = order(f"TERM-{i}", plan="classic-gloss", plan_text=None,
                      shoe={"model": "oxford", "size_eu": size, "upper": "leather", "colour": "black"})
            mes.put(f"{PREFIX}/mes/orders/TERM-{i}", json.dumps(o).encode())
        _wait(lambda: len(listener.codes("optimised")) >= 1, 120, "the first program")
        workers = list(listener.workers)
        assert workers and all(_running(p) for p in workers)
        svc.proc.send_signal(signal.SIGTERM)
        assert svc.proc.wait(timeout=60) == 0, svc.log()[-3000:]
        made = len(listener.codes("optimised"))
        mes.close()
    finally:
        if svc.alive():
            svc.proc.kill()
            svc.proc.wait()
        listener.close()
    assert all(not _running(p) for p in workers)  # terminated with the service
    stored = ProgramStore(tmp_path / "state" / "programs").keys()
    # the queued jobs were dropped (a job in progress may have stored its program just before the end)
    assert made <= len(stored) < 8, (made, stored)
