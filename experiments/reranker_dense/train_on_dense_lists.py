"""Issue 15, item 3: does the CSCC pair scorer learn to rank a dense map's near-duplicates when it is
trained on such lists? (Diagnosis: the shipped reranker was trained on keyframe lists, T_c 0.5 IoU apart,
and is served among map frames 3 apart, where it ranks below retrieval.)

Data (the campaign's split, experiments/campaign/README.md): fr1/rpy, map = every 3rd frame of the first
60 % (the dense protocol's map); training queries = the other frames of the first 60 %, each ranked only
against map frames more than --gap frames away in time (so its positives are revisits, like a later
query's, not its neighbours); validation = the dense protocol's queries (every 4th later frame) and, beside
it, the ICL-NUIM living room's. Centres and descriptors come from the shipped ONNX encoder (served
preprocessing), so only the pair scorer (CSCC, 51 k parameters; SCC and the encoder frozen) trains, on the
global top-20 of each query, with the list-wise loss on labels coverage > --positive.

    python experiments/reranker_dense/train_on_dense_lists.py --out experiments/reranker_dense/run1
    python experiments/reranker_dense/train_on_dense_lists.py --synthetic 8 --out experiments/reranker_dense/run2

--synthetic N adds the dense lists of N procedural scenes (the whole sequence: map every 3rd frame, the
others queries with the same gap), rendered on the fly (seed --synthetic-seed, not the training
dataset's seed 0).

Writes log.json (per epoch: loss; R@1 at 20/40/60 % of global, the shipped reranker and the trained one on
both validation scenes) and checkpoint.pt: the whole model with the scorer of the epoch of best mean R@1
over the three thresholds on fr1/rpy (the real validation scene; earlier epochs win ties), for
`placerec export --checkpoint`.
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path

import numpy as np
import torch

from model.checkpoint import load_model, save_checkpoint
from model.data.build.frameoverlap import coverage
from model.data.build.voxelsets import frame_voxel_set
from model.data.sources import open_source
from model.data.synthetic import SyntheticConfig, synthetic_scenes
from model.geometry.preprocess import preprocess_frame
from model.training.losses import rerank_loss
from service.retrieval_eval import DenseProtocol
from service.runtime import ModelRuntime

SHARED = Path("../shared/data")
THRESHOLDS = (0.2, 0.4, 0.6)


def embed_all(runtime: ModelRuntime, frames: list) -> tuple[np.ndarray, np.ndarray]:
    desc, cents = [], []
    for f in frames:
        e = runtime.embed(preprocess_frame(f, runtime.preprocess_config, widths=runtime.table_widths))
        desc.append(np.asarray(e.descriptor, np.float32))
        cents.append(np.asarray(e.centres, np.float32))
    return np.stack(desc), np.stack(cents)


def scene(runtime: ModelRuntime, src, gap: int | None, train_only: bool = False) -> dict:
    """Map / query embeddings and coverage of one sequence under the dense protocol; with `gap`, also the
    training queries of its map part. train_only: the whole sequence is map + training queries."""
    map_idx, val_idx = DenseProtocol().split(len(src))
    if train_only:
        map_idx, val_idx = list(range(0, len(src), 3)), []
    cut = map_idx[-1] + 1
    train_idx = [i for i in range(cut) if i % 3 != 0] if gap is not None else []
    frames = {i: src[i] for i in sorted(set(map_idx) | set(val_idx) | set(train_idx))}
    vox = {i: frame_voxel_set(f) for i, f in frames.items()}
    order = sorted(frames)
    desc, cents = embed_all(runtime, [frames[i] for i in order])
    row = {i: k for k, i in enumerate(order)}

    def block(queries: list[int]) -> dict:
        cov = np.array([[coverage(vox[q], vox[m]) for m in map_idx] for q in queries])
        return {"rows": np.array([row[q] for q in queries]), "frames": np.array(queries), "cov": cov}

    return {
        "desc": desc,
        "cents": cents,
        "map_rows": np.array([row[m] for m in map_idx]),
        "map_frames": np.array(map_idx),
        "val": block(val_idx) if val_idx else None,
        "train": block(train_idx) if train_idx else None,
    }


def candidates(s: dict, blk: dict, gap: int | None, top: int = 20) -> np.ndarray:
    cos = s["desc"][blk["rows"]] @ s["desc"][s["map_rows"]].T  # [Q x M]
    if gap is not None:
        near = np.abs(blk["frames"][:, None] - s["map_frames"][None, :]) <= gap
        cos = np.where(near, -np.inf, cos)
    return np.argsort(-cos, axis=1, kind="stable")[:, :top], cos


@torch.no_grad()
def r_s(pair: torch.nn.Module, s: dict, blk: dict, cand: np.ndarray) -> np.ndarray:
    q = torch.from_numpy(s["cents"][blk["rows"]])
    c = torch.from_numpy(s["cents"][s["map_rows"][cand]])
    return pair(q, c).numpy()


def recalls(blk: dict, order: np.ndarray) -> dict[str, float]:
    out = {}
    for t in THRESHOLDS:
        pos = blk["cov"] > t
        counted = pos.any(axis=1)
        hit = np.take_along_axis(pos, order[:, :1], axis=1)[:, 0]
        out[f"{int(t * 100)}"] = round(float(hit[counted].mean()), 3) if counted.any() else float("nan")
    return out


def evaluate(pair: torch.nn.Module, s: dict) -> dict[str, dict[str, float]]:
    blk = s["val"]
    cand, _ = candidates(s, blk, None)
    local = r_s(pair, s, blk, cand)
    reranked = np.take_along_axis(cand, np.argsort(-local, axis=1, kind="stable"), axis=1)
    return {"global": recalls(blk, cand), "reranked": recalls(blk, reranked)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model-dir", default="model/weights/cpu_fast")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--gap", type=int, default=30)
    ap.add_argument("--positive", type=float, default=0.5)
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--synthetic", type=int, default=0, help="Procedural scenes whose dense lists train too.")
    ap.add_argument("--synthetic-seed", type=int, default=101)
    ap.add_argument("--synthetic-frames", type=int, default=300)
    args = ap.parse_args()
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    runtime = ModelRuntime.from_dir(Path(args.model_dir))
    rpy = scene(runtime, open_source("tum", SHARED / "tum/rgbd_dataset_freiburg1_rpy"), args.gap)
    living = scene(runtime, open_source("redwood", SHARED / "icl_nuim/livingroom1_clean_micro"), None)
    synth = [
        scene(runtime, src, args.gap, train_only=True)
        for src in synthetic_scenes(
            args.synthetic, seed=args.synthetic_seed, cfg=SyntheticConfig(frames=args.synthetic_frames)
        )
    ]
    print(f"embedded in {time.time() - t0:.0f} s", flush=True)
    model = load_model(Path(args.model_dir) / "checkpoint.pt")
    model.eval()
    pair = model.reranker.pair
    # Every training scene's lists index one table of centres (the scenes' tables stacked).
    tables, q_parts, c_parts, l_parts, offset = [], [], [], [], 0
    for sc in [rpy, *synth]:
        tr = sc["train"]
        cand, _ = candidates(sc, tr, args.gap)
        lab = (np.take_along_axis(tr["cov"], cand, axis=1) > args.positive).astype(np.float32)
        useful = (lab.sum(1) > 0) & (lab.sum(1) < lab.shape[1])
        q_parts.append(tr["rows"][useful] + offset)
        c_parts.append(sc["map_rows"][cand[useful]] + offset)
        l_parts.append(lab[useful])
        tables.append(sc["cents"])
        offset += len(sc["cents"])
    q_rows, c_rows, labels = np.concatenate(q_parts), np.concatenate(c_parts), np.concatenate(l_parts)
    lists = [len(q) for q in q_parts]
    print(f"training lists with positives and negatives per scene: {lists}", flush=True)
    log = {"args": {k: str(v) for k, v in vars(args).items()}, "lists": lists, "epochs": []}
    log["epochs"].append({"epoch": 0, "rpy": evaluate(pair, rpy), "livingroom": evaluate(pair, living)})
    print(json.dumps(log["epochs"][-1]), flush=True)
    best = (np.mean(list(log["epochs"][0]["rpy"]["reranked"].values())), 0, copy.deepcopy(pair.state_dict()))
    opt = torch.optim.Adam(pair.parameters(), lr=args.lr)
    rng = np.random.default_rng(args.seed)
    cents = torch.from_numpy(np.concatenate(tables))
    for epoch in range(1, args.epochs + 1):
        pair.train()
        losses = []
        for idx in np.array_split(rng.permutation(len(q_rows)), max(1, len(q_rows) // args.batch)):
            scores = pair(cents[q_rows[idx]], cents[c_rows[idx]])
            loss = rerank_loss(scores, torch.from_numpy(labels[idx]), "listwise")
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
        pair.eval()
        entry = {"epoch": epoch, "loss": round(float(np.mean(losses)), 4), "s": round(time.time() - t0)}
        entry.update({"rpy": evaluate(pair, rpy), "livingroom": evaluate(pair, living)})
        log["epochs"].append(entry)
        print(json.dumps(entry), flush=True)
        score = float(np.mean(list(entry["rpy"]["reranked"].values())))
        if score > best[0]:
            best = (score, epoch, copy.deepcopy(pair.state_dict()))
        log["best_epoch"] = best[1]
        (args.out / "log.json").write_text(json.dumps(log, indent=1) + "\n")
    pair.load_state_dict(best[2])
    meta = {"trained_scorer": "CSCC pair scorer on fr1/rpy dense lists", "best_epoch": best[1], **log["args"]}
    save_checkpoint(args.out / "checkpoint.pt", model, meta)
    print(f"best epoch {best[1]} (rpy mean R@1 {best[0]:.3f}); wrote {args.out / 'checkpoint.pt'}")


if __name__ == "__main__":
    main()
