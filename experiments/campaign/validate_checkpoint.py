"""The campaign's dense validation (global and reranked R@1) of checkpoints, outside a training run.

    OMP_NUM_THREADS=1 python experiments/campaign/validate_checkpoint.py CKPT [CKPT ...] \
        --variant cpu_fast --cache-dir $RUNS/campaign/run/dense_val_cache [--shared ../shared/data]

The same scenes, split and code as the run's `val` events (model/training/validation.py validate_dense on
fr1/rpy and the ICL-NUIM living room), for checkpoints whose log holds only the global order (segment 1)
or that are no run's: --variant loads a checkpoint's weights into that variant's config, as `placerec
train --init` does (the shipped cpu weights as they start cpu_fast = the run's step 0). Prints one JSON
line per checkpoint: R@1 per scene, threshold and order, and the selection metrics.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

import torch  # noqa: E402

from model.checkpoint import read_checkpoint  # noqa: E402
from model.cscpr import CSCPRModel  # noqa: E402
from model.training.validation import DenseScene, DenseValidation, validate_dense  # noqa: E402
from model.variants import get_variant  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", type=Path, nargs="+")
    parser.add_argument("--variant", default=None, help="Load the weights into this variant (default: own).")
    parser.add_argument("--cache-dir", type=Path, default=None, help="The run's dense_val_cache.")
    parser.add_argument("--shared", type=Path, default=HERE.parents[1].parent / "shared" / "data")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cfg = get_variant(args.variant) if args.variant else read_checkpoint(args.checkpoints[0]).config
    scenes = (
        ("rpy", "tum", args.shared / "tum" / "rgbd_dataset_freiburg1_rpy"),
        ("livingroom", "redwood", args.shared / "icl_nuim" / "livingroom1_clean_micro"),
    )
    val = DenseValidation(
        tuple(DenseScene.build(n, k, p, cfg.preprocess, cache_dir=args.cache_dir) for n, k, p in scenes),
        select="rpy",
    )
    for path in args.checkpoints:
        model = CSCPRModel(cfg)
        model.load_state_dict(read_checkpoint(path).state_dict, strict=True)
        started = time.perf_counter()
        with torch.no_grad():
            result = validate_dense(model, val)
        r1 = {
            name: {t: {o: block[t][o]["r1"] for o in ("global", "rerank")} for t in ("20", "40", "60")}
            for name, block in result["scenes"].items()
        }
        line = {"checkpoint": str(path), "variant": cfg.name, "r1": r1, "global": result["global"]}
        line |= {"rerank": result["rerank"], "seconds": round(time.perf_counter() - started, 1)}
        print(json.dumps(line), flush=True)


if __name__ == "__main__":
    main()
