"""Global encoders: PoCo (spec 3.3), returning the place descriptor and the reranker's input tap."""
