"""The overlap-based dataset generator (spec 6, 11.7): any reader's scenes -> keyframes, labels, splits.

    from model.data.build.config import BuildConfig
    from model.data.build.pipeline import run
    report = run(BuildConfig(out=Path("ds"), source="tum", inputs=(Path("rgbd_dataset_freiburg1_rpy"),)))

Modules: config (frozen configs), voxelsets (oriented world voxel sets, side-aware overlap), keyframes
(Algorithm 1), labels (coverage, positives / negatives), database (dominating set), records (frames/*.npy),
labelfile (labels.json), inputs (scenes to build), scene (one scene folder, atomically), splits
(train / val / test), pipeline (the steps), stats (figures and histogram). Nothing heavy at import.
"""
