"""placerec.index: the map store (frame records) and the FAISS index derived from it."""
