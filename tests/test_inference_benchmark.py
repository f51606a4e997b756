"""`dexdrake bench inference`: its machine-relative figures (ratios measured in the same run)."""

import math

import pytest
import torch

from dexdrake.benchmarks.inference import gemm_gflops, inference_benchmark, linear_gflop


def test_linear_gflop_counts_every_matrix_product_of_a_call():
    network = torch.nn.Sequential(torch.nn.Linear(4, 3), torch.nn.ReLU(), torch.nn.Linear(3, 2))
    batch = torch.zeros(5, 4)
    assert linear_gflop([network], lambda: network(batch)) == pytest.approx(2 * 5 * (4 * 3 + 3 * 2) / 1e9)
    assert linear_gflop([network], lambda: network(torch.zeros(2, 7, 4))) == pytest.approx(2 * 14 * 18 / 1e9)
    network(batch)  # the counting hooks are gone again
    assert not any(layer._forward_hooks for layer in network)


def test_inference_benchmark_reports_ratios_of_the_same_run():
    figures = inference_benchmark(num_samples=8, repeats=1, warmup=0, threads=1)
    assert figures["gemm_gflops"] > 0 and figures["naive_gflop"] > 0
    # The default networks' products for 8 grasps: at least the generator's and evaluator's first layers
    # on the 4096-long BPS vector (~2 x 8 x 4096 x 512 each).
    assert figures["naive_gflop"] > 2 * 2 * 8 * 4096 * 512 / 1e9
    assert math.isclose(figures["speedup_vs_naive"], figures["naive_total_ms"] / figures["total_ms"], rel_tol=1e-2)
    assert math.isclose(figures["naive_gemm_bound_ms"], 1e3 * figures["naive_gflop"] / figures["gemm_gflops"],
                        rel_tol=1e-2)
    assert math.isclose(figures["total_per_gemm_bound"], figures["total_ms"] / figures["naive_gemm_bound_ms"],
                        rel_tol=1e-2)


def test_gemm_rate_is_a_rate():
    assert 0.1 < gemm_gflops(size=128, repeats=2) < 1e6
