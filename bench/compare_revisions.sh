#!/usr/bin/env bash
# Localize latency of an older revision and of this working tree side by side, on the same machine.
#
#   bench/compare_revisions.sh REV [grpc|rest] [ROUNDS]
#
# Checks REV out into a temporary git worktree (its compiled kernels built in place), then runs the
# localize benchmark (--queries 100 --duration 1 --clients 1: the latency part) ROUNDS times (default
# 2) in the order REV, tree, tree, REV, each against its own code and shipped model (PYTHONPATH points
# at the checkout, so its `placerec serve` is the one started). Alternating cancels most of the
# machine's slow drifts; prints one line per run: which, load average, five-stage p50 and p99 (ms),
# and the server's per-stage p50s. JSON results are kept in $OUT (default: a temporary folder).
set -euo pipefail
rev=${1:?usage: bench/compare_revisions.sh REV [grpc|rest] [ROUNDS]}
kind=${2:-grpc}
rounds=${3:-2}
here=$(cd "$(dirname "$0")/.." && pwd)
script=bench_localize_grpc.py
[ "$kind" = rest ] && script=bench_localize.py
out=${OUT:-$(mktemp -d)}
parent=$(mktemp -d)
old=$parent/placerec-$rev
export PLACEREC_SHARED_DATA=${PLACEREC_SHARED_DATA:-$here/../shared/data}
# Older benchmarks look for the data beside their checkout only.
ln -s "$(cd "$PLACEREC_SHARED_DATA/.." && pwd)" "$parent/shared"
git -C "$here" worktree add --detach -q "$old" "$rev"
trap 'git -C "$here" worktree remove --force "$old"; rm -rf "$parent"' EXIT
(cd "$old" && python setup.py -q build_ext --inplace > /dev/null 2>&1) || echo "warning: $rev's kernels did not build"
echo "results in $out"
for round in $(seq "$rounds"); do
  for which in old new new old; do
    root=$here
    [ "$which" = old ] && root=$old
    file=$out/${kind}_${which}_${round}_$(date +%s).json
    (cd "$root" && PYTHONPATH=$root python "bench/$script" --frames 10000 --queries 100 --duration 1 \
      --clients 1 --ingest-frames 4 --out "$file" > "$file.log" 2>&1)
    python - "$file" "$which" <<'PY'
import json, os, sys

d = json.load(open(sys.argv[1]))
lat = d["latency"]
stages = {k: v["p50"] for k, v in lat["server_stage_ms"].items()}
print(sys.argv[2], f"load {os.getloadavg()[0]:.2f}", lat["target_stages_ms"]["p50"],
      lat["target_stages_ms"]["p99"], stages, flush=True)
PY
  done
done
