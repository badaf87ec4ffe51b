"""`python -m surfacenet_addon bench --quick --json`: keys, positive figures, consistent ratio."""
import json

import torch

from surfacenet_addon import bench
from surfacenet_addon.surfacenet import SurfaceNetConfig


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
    for key in ("matmul_bf16_gflops", "matmul_fp32_gflops", "net_bf16_s32_gflops", "efficiency_bf16_s32"):
        assert res[key] > 0, key
    assert abs(res["efficiency_bf16_s32"] - res["net_bf16_s32_gflops"] / res["matmul_bf16_gflops"]) < 2e-3
    assert res["net_bf16_s32_batch"] >= 4
    rows = res["results"]
    assert {r["variant"] for r in rows} == {"plain", "optimised"}
    for r in rows:
        assert r["cubes_per_s"] > 0 and r["ms_per_cube"] > 0
        assert abs(r["gflops"] - bench.network_flops(32) * r["cubes_per_s"] / 1e9) < 0.01 * r["gflops"] + 0.5
