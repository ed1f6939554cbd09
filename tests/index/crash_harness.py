"""The crash experiment: writer processes SIGKILLed at random moments, and what survives them.

    python tests/index/crash_harness.py [--kills 200] [--budget-s 150] [--lanes 2] [--seed 1234] [--root DIR]

prints the figures (kills, acknowledged batches and frames, losses) and exits non-zero on any loss.
`test_crash.py` runs the same experiment under pytest.

Each round starts a run of `crash_writer.py` on a map (a process forked from a small server that has
the imports done) and kills it with SIGKILL after a random delay, or lets it kill itself between
Lance's commit and our manifest (the narrowest window); then reopens the store in this process and
checks:
  * the map's head is the last acknowledged operation, or the one after it (committed, but killed
    before it could print its ack) -- never an earlier one (no acknowledged frame lost);
  * the frames are exactly those of that operation prefix (a batch is all-or-nothing: no
    unacknowledged frame is half-present), byte-exact;
  * the FAISS index agrees with the records (each frame's descriptor finds that frame, nothing else
    is indexed).
Lanes (one map each) run in parallel threads, which also exercises several maps in one store.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parents[1]))

from index_checks import check_view  # noqa: E402
from index_ops import op, op_of_tag, state_after  # noqa: E402
from index_synth import TINY  # noqa: E402

from index import MapStore, OpenOptions  # noqa: E402

CHILD = HERE / "crash_writer.py"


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
    last_op: int = -1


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
                time.sleep(lane.rng.uniform(0.0, 0.5))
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
            lane.last_op = head
    finally:
        server.stdin.write("QUIT\n")
        server.stdin.close()
        server.wait(timeout=30)


@dataclass(frozen=True)
class CrashReport:
    """The figures of one experiment."""

    kills: int  # SIGKILLs from outside at a random moment
    self_kills: int  # SIGKILLs the writer sent itself after Lance's commit, before our manifest
    seconds: float
    acked_batches: int
    acked_frame_writes: int  # frames written by acknowledged batches (each re-checked after later kills)
    final_frames: int  # frames the maps hold at the end, every one checked byte-exact
    committed_unacked: int  # batches that committed but were killed before printing their ack
    rolled_back: int  # unacknowledged Lance versions the next writer rolled back
    failures: tuple[str, ...]  # losses, torn batches, index disagreements: must be empty

    def summary(self) -> str:
        """One line for logs and the issue note."""
        return (
            f"crash test: {self.kills} SIGKILLs at random moments + {self.self_kills} self-kills between "
            f"Lance's commit and the acknowledgement, {self.seconds:.1f} s; {self.acked_batches} acknowledged "
            f"batches ({self.acked_frame_writes} frame writes), {self.final_frames} frames at the end, all "
            f"intact; {self.committed_unacked} committed-but-unacknowledged batches kept; "
            f"{self.rolled_back} unacknowledged Lance versions rolled back; "
            f"{len(self.failures)} failures (losses or torn batches)"
        )


def run_experiment(
    root: Path, *, min_kills: int, budget_s: float, lanes: int = 2, seed: int = 1234
) -> CrashReport:
    """Kill writers until `min_kills` outside kills or `budget_s` seconds, checking after each."""
    store = MapStore(root)
    work = root.parent / f"{root.name}-runs"
    work.mkdir(exist_ok=True)
    all_lanes = [Lane(f"crash{k}", random.Random(seed + k)) for k in range(lanes)]
    for lane in all_lanes:
        store.create_map(lane.name, TINY)
    stop = threading.Event()
    deadline = time.monotonic() + budget_s
    threads = [
        threading.Thread(target=_run_lane, args=(root, lane, deadline, stop, work)) for lane in all_lanes
    ]

    def enough() -> None:
        while not stop.is_set() and time.monotonic() < deadline:
            if sum(lane.kills for lane in all_lanes) >= min_kills:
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

    failures = [f for lane in all_lanes for f in lane.failures]
    final_frames = 0
    if not failures:
        for lane in all_lanes:  # every frame, full record, with and without the centres slab
            for slab in (True, False):
                options = OpenOptions(write_index_cache=False, centres_slab=slab, hash_threads=1)
                with store.open_map(lane.name, options) as m:
                    expected = state_after(lane.last_op)
                    try:
                        check_view(m.snapshot(), expected, full_records=len(expected))
                        m.verify()
                    except AssertionError as exc:
                        failures.append(f"final check of {lane.name}: {exc}")
            final_frames += len(state_after(lane.last_op))
    rolled_back = sum(
        (work / f"{lane.name}.stderr").read_text().count("were never acknowledged") for lane in all_lanes
    )
    return CrashReport(
        kills=sum(lane.kills for lane in all_lanes),
        self_kills=sum(lane.self_kills for lane in all_lanes),
        seconds=elapsed,
        acked_batches=sum(len(lane.acked) for lane in all_lanes),
        acked_frame_writes=sum(len(op(i)[1]) for lane in all_lanes for i in lane.acked if op(i)[0] == "add"),
        final_frames=final_frames,
        committed_unacked=sum(lane.committed_unacked for lane in all_lanes),
        rolled_back=rolled_back,
        failures=tuple(failures),
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=200, help="stop after this many outside SIGKILLs")
    parser.add_argument("--budget-s", type=float, default=150.0, help="or after this many seconds")
    parser.add_argument("--lanes", type=int, default=2, help="maps written in parallel")
    parser.add_argument("--seed", type=int, default=1234)
    parser.add_argument("--root", type=Path, default=None, help="store folder (default: a temporary one)")
    args = parser.parse_args()
    root = args.root or Path(tempfile.mkdtemp(prefix="crash-")) / "store"
    report = run_experiment(
        root, min_kills=args.kills, budget_s=args.budget_s, lanes=args.lanes, seed=args.seed
    )
    print(report.summary())
    for failure in report.failures:
        print("FAILURE:", failure)
    return 1 if report.failures else 0


if __name__ == "__main__":
    sys.exit(main())
