"""Recall@K evaluation (spec 7, 11.7): predictions export, retrieval protocol, global and reranked
rankings, the geometric (FPFH + RANSAC + Kabsch) baseline, reports and plots."""
