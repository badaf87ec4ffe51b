"""`python -m surfacenet_addon bench --quick --json`: keys, positive figures, consistent ratio."""
import json

import torch

from surfacenet_addon import bench
from surfacenet_addon.network.runtime import cpu_capability
from surfacenet_addon.network.surfacenet import SurfaceNetConfig


def test_flops_from_layer_shapes_match_the_paper_and_a_hand_count():
    c = SurfaceNetConfig().channels()
    s = 32
    v = [s ** 3, (s // 2) ** 3, (s // 4) ** 3]

    def conv(cin, cout, vox, k=3):
        return 2 * cin * cout * k ** 3 * vox

    hand = (conv(6, c["l1"], v[0]) + 2 * conv(c["l1"], c["l1"], v[0])
            + conv(c["l1"], c["l2"], v[1]) + 2 * conv(c["l2"], c["l2"], v[1])
            + conv(c["l2"], c["l3"], v[2]) + 2 * conv(c["l3"], c["l3"], v[2])
            + conv(c["l3"], c["l4"], v[2]) + 2 * conv(c["l4"], c["l4"], v[2])
            + conv(c["l1"], 16, v[0], 1) + conv(c["l2"], 16, v[1], 1) + conv(c["l3"], 16, v[2], 1) + conv(c["l4"], 16, v[2], 1)
            + conv(64, c["l5"], v[0]) + conv(c["l5"], c["l5"], v[0]) + conv(c["l5"], 1, v[0], 1))
    assert bench.network_flops(32) == hand
    assert abs(bench.network_flops(32) / 1e9 - 44.6) < 0.2  # NOTES: 44.6 GFLOP per 32³ cube
    assert abs(bench.network_flops(64) / 1e9 - 356) < 1  # and 356 per 64³
    layers = bench.network_flops(32, per_layer=True)
    l5 = sum(f for name, f in layers.items() if name.startswith("l5"))
    assert abs(l5 / hand - 0.65) < 0.01  # "65 % of it in the two l5 convs"


def test_quick_json(capsys):
    threads = torch.get_num_threads()
    # One thread: on a shared 2-core machine two OpenMP threads can stall for minutes.
    assert bench.main(["--quick", "--json", "--threads", "1"]) == 0
    assert torch.get_num_threads() == threads
    last = capsys.readouterr().out.strip().splitlines()[-1]
    res = json.loads(last)
    best = cpu_capability().native[0]  # bf16 on AMX / AVX512-BF16 CPUs, fp32 elsewhere
    assert res["native_precisions"] == list(cpu_capability().native)
    for key in (f"matmul_{best}_gflops", f"net_{best}_s32_gflops", f"efficiency_{best}_s32"):
        assert res[key] > 0, key
    assert abs(res[f"efficiency_{best}_s32"] - res[f"net_{best}_s32_gflops"] / res[f"matmul_{best}_gflops"]) < 2e-3
    assert res[f"net_{best}_s32_batch"] >= 4
    rows = res["results"]
    assert {r["variant"] for r in rows} == {"plain", "optimised"}
    assert {r["precision"] for r in rows} == {best}
    for r in rows:
        assert r["cubes_per_s"] > 0 and r["ms_per_cube"] > 0
        assert abs(r["gflops"] - bench.network_flops(32) * r["cubes_per_s"] / 1e9) < 0.01 * r["gflops"] + 0.5


def test_only_native_precisions_are_timed_and_the_rest_is_said(capsys):
    """An emulated precision is never timed (bf16 on an AVX2 CPU took minutes); asking for it
    names it as skipped with the reason, and the native one is still measured."""
    cap = cpu_capability()
    asked = ["fp32", "bf16", "fp16"]
    args = bench.build_parser().parse_args(["--precisions", ",".join(asked)])
    keep, skipped = bench.native_plan(args, cap.native)
    assert keep == [p for p in asked if p in cap.native] and "fp32" in keep
    assert skipped == [p for p in asked if p not in cap.native] and "fp16" in skipped
    assert bench.main(["--precisions", "fp16,fp32", "--sizes", "16", "--batches", "1", "--variants", "optimised",
                       "--rounds", "1", "--threads", "1", "--json"]) == 0
    out = capsys.readouterr().out
    res = json.loads(out.strip().splitlines()[-1])
    assert res["skipped_precisions"] == {"fp16": cap.why_not["fp16"]}
    assert "skipped fp16: " in out
    assert "matmul_fp16_gflops" not in res and res["matmul_fp32_gflops"] > 0
    assert [r["precision"] for r in res["results"]] == ["fp32"]
    # The peak is the best of both CPU libraries: MKL's sgemm alone ran at half of oneDNN's on
    # an AMD CPU with AVX-512, which rated the network above 100 % of "the peak".
    libs = res["matmul_fp32_by_library"]
    assert set(libs) == set(bench.CPU_MATMUL_LIBRARIES) and min(libs.values()) > 0
    assert res["matmul_fp32_gflops"] == max(libs.values()) == max(res["matmul_fp32_by_size"].values())
