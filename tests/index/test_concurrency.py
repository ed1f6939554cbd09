"""Readers during writes, in threads and in another process: no errors, no torn reads (a search at
version v returns only frames of version v, with the content of version v); several writer processes
serialise on the map's lock without losing a batch."""

from __future__ import annotations

import os
import random
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from index_checks import check_view
from index_ops import op, state_after
from index_synth import TINY, make_record

from index import Map, MapStore

HERE = Path(__file__).resolve().parent
ENV = dict(os.environ, PYTHONPATH=str(HERE.parents[1]))


def _apply(m: Map, i: int) -> int:
    kind, frames = op(i)
    if kind == "add":
        return m.add_frames([make_record(fid, generation=gen) for fid, gen in frames], tag=f"op-{i}")
    return m.delete_frames([fid for fid, _ in frames], tag=f"op-{i}")


@pytest.mark.slow
def test_reader_threads_never_see_a_torn_version(store: MapStore) -> None:
    store.create_map("c", TINY)
    m = store.open_map("c")
    expected: dict[int, dict[str, int]] = {m.version: {}}
    done = threading.Event()
    errors: list[str] = []
    reads = [0]

    def reader(seed: int) -> None:
        rng = random.Random(seed)
        try:
            while not done.is_set():
                view = m.snapshot()
                while view.version not in expected:  # the writer records it right after commit returns
                    time.sleep(0.0005)
                state = expected[view.version]
                if not state:
                    continue
                fid = rng.choice(sorted(state))
                hits = view.search(make_record(fid, generation=state[fid]).descriptor, 6)
                assert hits[0].frame_id == fid
                assert all(h.frame_id in state for h in hits), (view.version, hits)
                centres = view.fetch_centres([h.frame_id for h in hits])
                for k, h in enumerate(hits):
                    assert np.array_equal(
                        centres.centres[k], make_record(h.frame_id, generation=state[h.frame_id]).centres
                    )
                # the map-level call sees some complete version too
                assert m.search(make_record(fid, generation=state[fid]).descriptor, 1)
                reads[0] += 1
                time.sleep(0.001)  # leave the GIL to the writer now and then
        except Exception as exc:  # reported by the main thread
            errors.append(repr(exc))

    threads = [threading.Thread(target=reader, args=(k,)) for k in range(3)]
    for t in threads:
        t.start()
    try:
        for i in range(24):
            v = _apply(m, i)
            expected[v] = state_after(i)
    finally:
        done.set()
        for t in threads:
            t.join()
    assert not errors, errors[:3]
    assert reads[0] > 50
    check_view(m.snapshot(), state_after(23))


@pytest.mark.slow
def test_reader_process_during_writes(store: MapStore) -> None:
    store.create_map("p", TINY)
    reader = subprocess.Popen(
        [sys.executable, str(HERE / "reader_proc.py"), str(store.root), "p", "2.5"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=ENV,
    )
    with store.open_map("p") as m:
        i = 0
        while reader.poll() is None:
            _apply(m, i)
            i += 1
    out = reader.stdout.read()
    assert reader.returncode == 0, out
    _, n_reads, n_versions = out.split()
    assert int(n_reads) > 20 and int(n_versions) > 5, out


@pytest.mark.slow
def test_writer_processes_serialise_on_the_lock(store: MapStore) -> None:
    store.create_map("w", TINY)
    procs = [
        subprocess.Popen(
            [sys.executable, str(HERE / "ingest_proc.py"), str(store.root), "w", prefix, "8"],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=ENV,
        )
        for prefix in ("p1", "p2")
    ]
    with store.open_map("w") as m:
        for b in range(8):
            m.add_frames([make_record(f"p0-{b}-{j}") for j in range(4)])
    outs = [p.communicate(timeout=120)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    with store.open_map("w") as m:
        assert [v.version for v in m.versions()] == list(range(1, 26))  # 24 commits, none lost or merged
        check_view(m.snapshot(), {f"p{k}-{b}-{j}": 0 for k in range(3) for b in range(8) for j in range(4)})
        m.verify()
