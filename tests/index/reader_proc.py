"""Child process of the concurrency test: reads a map while another process writes `index_ops` to it.

    python reader_proc.py ROOT MAP SECONDS

Repeatedly refreshes, takes a snapshot and checks it against the state its version's tag says
(exact frame set, search results only from that version, centres byte-exact). Prints
"OK <reads> <versions seen>" and exits 0, or prints the failure and exits 1.
"""

from __future__ import annotations

import random
import sys
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parents[1]))

import numpy as np  # noqa: E402
from index_ops import op_of_tag, state_after  # noqa: E402
from index_synth import make_record  # noqa: E402

from index import MapStore, OpenOptions  # noqa: E402


def main() -> int:
    root, name, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
    m = MapStore(root).open_map(name, OpenOptions(write_index_cache=False, build_threads=1, hash_threads=1))
    rng = random.Random(7)
    reads, versions = 0, set()
    deadline = time.monotonic() + seconds
    try:
        while time.monotonic() < deadline:
            m.refresh()
            view = m.snapshot()
            tags = {v.version: v.tag for v in m.versions()}
            state = state_after(op_of_tag(tags[view.version]))
            versions.add(view.version)
            assert set(view.frame_ids()) == set(state), f"v{view.version}: frame set differs"
            for fid in rng.sample(sorted(state), min(3, len(state))):
                hits = view.search(make_record(fid, generation=state[fid]).descriptor, 5)
                assert hits[0].frame_id == fid, (view.version, fid, hits)
                assert all(h.frame_id in state for h in hits), f"v{view.version}: foreign frame in {hits}"
                centres = view.fetch_centres([h.frame_id for h in hits])
                for k, h in enumerate(hits):
                    want = make_record(h.frame_id, generation=state[h.frame_id])
                    assert np.array_equal(centres.centres[k], want.centres), (view.version, h.frame_id)
                reads += 1
    except Exception:
        traceback.print_exc()
        return 1
    print(f"OK {reads} {len(versions)}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
