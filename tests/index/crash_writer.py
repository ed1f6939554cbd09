"""Child process of the crash test: applies `index_ops` operations to a map, reporting each ack.

    python crash_writer.py ROOT MAP START COUNT SELF_KILL_AT OUT     one writer run
    python crash_writer.py --serve                                   a fork server of such runs

A run writes "READY" to OUT once the map is open, then "ACK <i> <version>" after operation i's commit
returned, i.e. once it is acknowledged (each line one unbuffered write, so a SIGKILL never loses a
line that was written). SELF_KILL_AT >= 0 makes operation SELF_KILL_AT SIGKILL its own process right
after Lance committed and before our manifest acknowledges it: the narrowest crash window.

The fork server imports everything once, then forks one process per "RUN <args...>" line on stdin,
answering "PID <pid>" and, once that process is gone, "EXIT <pid> <status>" (status = -signal). Each
run is still a separate process that the test kills with SIGKILL; the server only saves the ~0.5 s of
interpreter start and imports per run, so the test affords 100+ kills on two cores.
"""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parents[1]))

from index_ops import op  # noqa: E402
from index_synth import make_record  # noqa: E402

import index.map as map_module  # noqa: E402
from index import MapStore, OpenOptions  # noqa: E402


def run(root: str, name: str, start: int, count: int, self_kill_at: int, out_path: str) -> None:
    """Apply operations start .. start+count-1 to map `name`, reporting to `out_path`."""
    out = os.open(out_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    current = {"op": -1}
    real_save = map_module.save_manifest

    def save_or_die(map_dir: Path, manifest: object) -> None:
        if current["op"] == self_kill_at:
            os.kill(os.getpid(), signal.SIGKILL)
        real_save(map_dir, manifest)

    map_module.save_manifest = save_or_die
    # Rewrite the index cache after every commit, so kills also land in cache writes.
    options = OpenOptions(
        index_cache_min_changes=0, index_cache_fraction=0.0, build_threads=1, hash_threads=1
    )
    m = MapStore(root).open_map(name, options)
    os.write(out, b"READY\n")
    for i in range(start, start + count):
        current["op"] = i
        kind, frames = op(i)
        if kind == "add":
            version = m.add_frames([make_record(fid, generation=gen) for fid, gen in frames], tag=f"op-{i}")
        else:
            version = m.delete_frames([fid for fid, _ in frames], tag=f"op-{i}")
        os.write(out, f"ACK {i} {version}\n".encode())


def serve() -> None:
    """The fork server loop (see the module docstring)."""
    for line in sys.stdin:
        words = line.split()
        if not words or words[0] == "QUIT":
            break
        args = words[1:]
        pid = os.fork()
        if pid == 0:  # the run: never returns into the server loop
            code = 0
            try:
                run(args[0], args[1], int(args[2]), int(args[3]), int(args[4]), args[5])
            except BaseException as exc:  # reported through the exit status and stderr
                print(f"run failed: {exc!r}", file=sys.stderr, flush=True)
                code = 1
            os._exit(code)
        print(f"PID {pid}", flush=True)
        _, status = os.waitpid(pid, 0)
        code = -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
        print(f"EXIT {pid} {code}", flush=True)


if __name__ == "__main__":
    if sys.argv[1:] == ["--serve"]:
        serve()
    else:
        a = sys.argv[1:]
        run(a[0], a[1], int(a[2]), int(a[3]), int(a[4]), a[5])
