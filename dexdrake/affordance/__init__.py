"""DexAfford-Prompt: task-oriented grasping's upstream stages, each a pluggable backend.

object naming (`naming`: the scene's ground truth, or an OpenAI-compatible chat endpoint on the RGB
image) -> part reasoning (`reasoning`: the built-in task x family table, or the endpoint with the
paper's few-shot prompt) -> part segmentation (`segmentation`: per-part render labels, or a mask
image) -> the KNN filter (`knn`: the paper's palm-to-part-centroid cost, or the contact-aware one).
`docs/affordance.md` documents the table, the backends and the measured comparison.
"""
