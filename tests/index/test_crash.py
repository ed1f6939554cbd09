"""Crash safety with real processes: a writer is SIGKILLed at random moments, >= 100 times.

Each round starts `crash_writer.py` on a map, kills it after a random delay (or lets it kill itself
between Lance's commit and our manifest), then reopens the store in this process and checks:
  * the map's head is the last acknowledged operation, or the one after it (committed, but killed
    before it could print its ack) -- never an earlier one (no acknowledged frame lost);
  * the frames are exactly those of that operation prefix (a batch is all-or-nothing), byte-exact;
  * the FAISS index agrees with the records.
Two maps are driven in parallel (one per core), which also exercises several maps in one store.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from index_checks import check_view
from index_ops import op, op_of_tag, state_after
from index_synth import TINY

from index import MapStore, OpenOptions

HERE = Path(__file__).resolve().parent
CHILD = HERE / "crash_writer.py"
MIN_KILLS = 200
TIME_BUDGET_S = 70.0
LANES = 2


@dataclass
class Lane:
    name: str
    rng: random.Random
    kills: int = 0
    self_kills: int = 0
    rounds: int = 0
    acked: set[int] = field(default_factory=set)
    committed_unacked: int = 0
    failures: list[str] = field(default_factory=list)


def _head_op(root: Path, name: str) -> tuple[int, int]:
    """(operation index of the head, version), checking the whole state on the way."""
    options = OpenOptions(write_index_cache=False, build_threads=1, hash_threads=1)
    m = MapStore(root).open_map(name, options)
    try:
        head = m.versions()[-1]
        assert head.version == m.version
        i = op_of_tag(head.tag)
        check_view(m.snapshot(), state_after(i), full_records=2)
        return i, m.version
    finally:
        m.close()


def _wait_ready(path: Path, timeout_s: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and path.read_bytes().startswith(b"READY\n"):
            return True
        time.sleep(0.002)
    return False


def _run_lane(root: Path, lane: Lane, deadline: float, stop: threading.Event, work: Path) -> None:
    # One thread per BLAS pool: the server forks, and a forked child must not inherit a half pool.
    env = dict(os.environ, PYTHONPATH=str(HERE.parents[1]), OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    with open(work / f"{lane.name}.stderr", "w") as err:
        server = subprocess.Popen(
            [sys.executable, str(CHILD), "--serve"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
            env=env,
        )
    assert server.stdin is not None and server.stdout is not None
    last = -1
    try:
        while not stop.is_set() and time.monotonic() < deadline:
            lane.rounds += 1
            start = last + 1
            self_kill = lane.rounds % 5 == 0
            kill_at = start + lane.rng.randrange(0, 4) if self_kill else -1
            out = work / f"{lane.name}-{lane.rounds}.out"
            server.stdin.write(f"RUN {root} {lane.name} {start} 100000 {kill_at} {out}\n")
            server.stdin.flush()
            pid = int(server.stdout.readline().split()[1])
            if not _wait_ready(out):
                os.kill(pid, signal.SIGKILL)
                lane.failures.append(f"run did not start; see {lane.name}.stderr")
                return
            if not self_kill:
                time.sleep(lane.rng.uniform(0.0, 0.3))
                os.kill(pid, signal.SIGKILL)
            words = server.stdout.readline().split()
            if words[:2] != ["EXIT", str(pid)] or int(words[2]) != -signal.SIGKILL:
                lane.failures.append(f"run ended with {words}, not by SIGKILL; see {lane.name}.stderr")
                return
            if self_kill:
                lane.self_kills += 1
            else:
                lane.kills += 1
            lines = out.read_text().splitlines()
            acks = [int(line.split()[1]) for line in lines if line.startswith("ACK ")]
            assert acks == list(range(start, start + len(acks)))
            lane.acked.update(acks)
            last_acked = acks[-1] if acks else start - 1
            try:
                head, _ = _head_op(root, lane.name)
            except AssertionError as exc:
                lane.failures.append(f"round {lane.rounds}: {exc}")
                return
            if head not in (last_acked, last_acked + 1):
                lane.failures.append(
                    f"round {lane.rounds}: head is op {head}, last acknowledged op {last_acked}"
                )
                return
            lane.committed_unacked += head - last_acked
            last = head
    finally:
        server.stdin.write("QUIT\n")
        server.stdin.close()
        server.wait(timeout=30)


@pytest.mark.slow
def test_writer_killed_at_random_moments_never_loses_or_tears_a_batch(tmp_path: Path) -> None:
    root = tmp_path / "store"
    store = MapStore(root)
    lanes = [Lane(f"crash{k}", random.Random(1234 + k)) for k in range(LANES)]
    for lane in lanes:
        store.create_map(lane.name, TINY)
    stop = threading.Event()
    deadline = time.monotonic() + TIME_BUDGET_S
    work = tmp_path / "runs"
    work.mkdir()
    threads = [threading.Thread(target=_run_lane, args=(root, lane, deadline, stop, work)) for lane in lanes]

    def enough() -> None:
        while not stop.is_set() and time.monotonic() < deadline:
            if sum(lane.kills for lane in lanes) >= MIN_KILLS:
                stop.set()
            time.sleep(0.05)

    watcher = threading.Thread(target=enough)
    started = time.monotonic()
    for t in [*threads, watcher]:
        t.start()
    for t in threads:
        t.join()
    stop.set()
    watcher.join()
    elapsed = time.monotonic() - started

    failures = [f for lane in lanes for f in lane.failures]
    assert not failures, "\n".join(failures)
    kills = sum(lane.kills for lane in lanes)
    self_kills = sum(lane.self_kills for lane in lanes)
    acked_ops = sum(len(lane.acked) for lane in lanes)
    # Frames written by acknowledged batches (each checked present and intact after every later kill).
    acked_frames = sum(len(op(i)[1]) for lane in lanes for i in lane.acked if op(i)[0] == "add")
    report = (
        f"crash test: {kills} SIGKILLs + {self_kills} self-kills after Lance's commit, {elapsed:.1f} s, "
        f"{acked_ops} acknowledged batches ({acked_frames} frame writes), "
        f"{sum(lane.committed_unacked for lane in lanes)} committed-but-unacknowledged, 0 lost"
    )
    rolled_back = sum(
        (work / f"{lane.name}.stderr").read_text().count("were never acknowledged") for lane in lanes
    )
    report += f"; next writers rolled back {rolled_back} unacknowledged Lance versions"
    print(report)
    assert kills >= MIN_KILLS, report
    # The store stays healthy: deep verification passes on every map.
    for lane in lanes:
        with store.open_map(lane.name) as m:
            m.verify()
