"""Child process of the concurrency test: one of several writers of the same map.

    python ingest_proc.py ROOT MAP PREFIX BATCHES

Adds BATCHES batches of 4 frames "<PREFIX>-<b>-<j>", then prints "DONE <versions>".
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parents[1]))

from index_synth import make_record  # noqa: E402

from index import MapStore, OpenOptions  # noqa: E402


def main() -> None:
    root, name, prefix, batches = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    m = MapStore(root).open_map(name, OpenOptions(build_threads=1, hash_threads=1))
    versions = [m.add_frames([make_record(f"{prefix}-{b}-{j}") for j in range(4)]) for b in range(batches)]
    print("DONE " + " ".join(map(str, versions)), flush=True)


if __name__ == "__main__":
    main()
