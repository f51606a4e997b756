"""CPU latency of the inference path: BPS encoding + generating N grasps + scoring them.

`inference_benchmark` uses randomly initialised default-size networks (the latency does not depend on
the weights) and a synthetic 2,000-point partial cloud of a 6 x 8 x 12 cm box, and reports medians over
`repeats` runs in milliseconds:

    encode_ms       centroid frame + BPS (4096 nearest distances)
    generate_ms     FastGenerator: N latents -> N grasps (6-D -> matrix, 2.5 cm pull-back)
    evaluate_ms     FastEvaluator: N scores (sigmoid)
    total_ms        GraspModel.generate end to end (encode + generate + evaluate + numpy conversion)
    total_min_ms    the fastest of those runs (a shared machine's noise shows as median >> min)
    precision       the per-sample products' dtype of those figures ("auto": bfloat16 on AMX CPUs)
    float32_total_ms  total_ms with float32 per-sample products (equal to the module to 1e-5)
    naive_total_ms  the same with the plain modules in eval mode (every sample through the full network)
    threads         torch intra-op threads used

Figures that compare the machine with itself, measured in the same run (the milliseconds above differ
5x between machines: AMX bfloat16 against plain float32 GEMM):

    speedup_vs_naive       naive_total_ms / total_ms
    gemm_gflops            this machine's float32 GEMM rate (GFLOP/s, 1024 x 1024 matrices, the same threads)
    naive_gflop            the naive path's matrix products per call (GFLOP, counted on its Linear layers)
    naive_gemm_bound_ms    naive_gflop at gemm_gflops: the naive path's products at the machine's GEMM rate
    total_per_gemm_bound   total_ms / naive_gemm_bound_ms (below 1: the fast path costs less than the naive
                           network's products alone would at full GEMM speed)

Noise: torch's libgomp worker threads spin for a while after each parallel region and then compete
with open3d's TBB threads during the next call's BPS search (about 0.8 ms of `total_ms` on 2 cores).
Setting ``GOMP_SPINCOUNT=20000`` in the environment before torch is imported removes most of that
(measured: total 15.9 -> 15.0 ms); this module does not set it.
"""

from __future__ import annotations

import os
import statistics
import time

import numpy as np
import torch

from dexdrake.benchmarks.clouds import synthetic_cloud
from dexdrake.learning import bps as bps_module
from dexdrake.learning.inference import FastEvaluator, FastGenerator, GraspModel, pull_back
from dexdrake.learning.networks import DexEvaluator, DexGenerator


def _times_ms(function, repeats: int, warmup: int) -> list[float]:
    for _ in range(warmup):
        function()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(1e3 * (time.perf_counter() - start))
    return times


def _median_ms(function, repeats: int, warmup: int) -> float:
    return statistics.median(_times_ms(function, repeats, warmup))


def gemm_gflops(size: int = 1024, repeats: int = 5) -> float:
    """This machine's float32 matrix-product rate (GFLOP/s): the best of ``repeats`` size x size products
    with torch's current threads."""
    generator = torch.Generator().manual_seed(0)
    a = torch.randn(size, size, generator=generator)
    b = torch.randn(size, size, generator=generator)
    fastest_ms = min(_times_ms(lambda: a @ b, repeats, 2))
    return 2.0 * size**3 / (fastest_ms * 1e-3) / 1e9


def linear_gflop(modules, function) -> float:
    """GFLOP of the matrix products (2 x rows x in x out per `torch.nn.Linear` call) of ``modules`` while
    ``function()`` runs once."""
    total = [0]

    def count(layer, inputs, _output):
        rows = inputs[0].numel() // layer.in_features
        total[0] += 2 * rows * layer.in_features * layer.out_features

    handles = [layer.register_forward_hook(count) for module in modules for layer in module.modules()
               if isinstance(layer, torch.nn.Linear)]
    try:
        with torch.no_grad():
            function()
    finally:
        for handle in handles:
            handle.remove()
    return total[0] / 1e9


def inference_benchmark(num_samples: int = 1000, repeats: int = 20, warmup: int = 3, threads: int | None = None, seed: int = 0,
                        precision: str = "auto") -> dict:
    """Median latencies (ms) of the real-time path and of the naive path; see the module docstring."""
    previous_threads = torch.get_num_threads()
    threads = int(threads or os.cpu_count() or 1)
    torch.set_num_threads(threads)
    try:
        torch.manual_seed(seed)
        generator = DexGenerator().eval()
        evaluator = DexEvaluator().eval()
        cloud_C = synthetic_cloud(seed=seed)
        fast_model = GraspModel(generator, evaluator, fast=True, precision=precision)
        float32_model = GraspModel(generator, evaluator, fast=True, precision="float32")
        naive_model = GraspModel(generator, evaluator, fast=False)
        fast_generator: FastGenerator = fast_model.fast_generator
        fast_evaluator: FastEvaluator = fast_model.fast_evaluator
        bps, _ = bps_module.encode_cloud(cloud_C)
        bps_tensor = torch.from_numpy(bps).unsqueeze(0)
        sample = fast_generator.sample(bps_tensor, num_samples, torch.Generator().manual_seed(seed))
        rotations = sample.rotation
        translations = pull_back(rotations, sample.translation)

        def generate():
            s = fast_generator.sample(bps_tensor, num_samples, torch.Generator().manual_seed(seed))
            pull_back(s.rotation, s.translation)

        def evaluate():
            torch.sigmoid(fast_evaluator(bps_tensor, rotations, translations))

        total_times = _times_ms(lambda: fast_model.generate(cloud_C, num_samples, seed=seed), repeats, warmup)
        naive_gflop = linear_gflop((generator, evaluator), lambda: naive_model.generate(cloud_C, num_samples, seed=seed))
        machine_gflops = gemm_gflops()
        result = {
            "encode_ms": _median_ms(lambda: bps_module.encode_cloud(cloud_C), repeats, warmup),
            "generate_ms": _median_ms(generate, repeats, warmup),
            "evaluate_ms": _median_ms(evaluate, repeats, warmup),
            "total_ms": statistics.median(total_times),
            "total_min_ms": min(total_times),
            "precision": fast_generator.precision,
            "float32_total_ms": _median_ms(lambda: float32_model.generate(cloud_C, num_samples, seed=seed), repeats, warmup),
            "naive_total_ms": _median_ms(
                lambda: naive_model.generate(cloud_C, num_samples, seed=seed), max(3, repeats // 4), 1
            ),
            "threads": threads,
            "num_samples": int(num_samples),
            "cloud_points": int(cloud_C.shape[0]),
            "gemm_gflops": machine_gflops,
            "naive_gflop": naive_gflop,
        }
        result["speedup_vs_naive"] = result["naive_total_ms"] / result["total_ms"]
        result["naive_gemm_bound_ms"] = 1e3 * naive_gflop / machine_gflops
        result["total_per_gemm_bound"] = result["total_ms"] / result["naive_gemm_bound_ms"]
        return {key: round(value, 3) if isinstance(value, float) else value for key, value in result.items()}
    finally:
        torch.set_num_threads(previous_threads)
