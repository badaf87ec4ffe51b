"""Capability-aware device and precision choice (runtime.py)."""
import pytest
import torch

from surfacenet_addon.errors import InputError
from surfacenet_addon.network.runtime import choose_runtime, cpu_capability, cpu_flags, mps_available, resolve_device

# Flag sets as /proc/cpuinfo lists them (abridged) for the kinds of CPU users have.
AVX2_LAPTOP = {"sse4_2", "avx", "avx2", "fma", "f16c"}
AVX512_NO_BF16 = AVX2_LAPTOP | {"avx512f", "avx512bw", "avx512vl", "avx512dq", "avx512_vnni"}
ZEN4 = AVX512_NO_BF16 | {"avx512_bf16"}
SAPPHIRE_RAPIDS = ZEN4 | {"amx_bf16", "amx_tile", "amx_int8"}


@pytest.mark.parametrize("flags, kernels, native", [
    (AVX2_LAPTOP, "AVX2", ("fp32",)),
    (AVX512_NO_BF16, "AVX512", ("fp32",)),
    (ZEN4, "AVX512-BF16", ("bf16", "fp32")),
    (SAPPHIRE_RAPIDS, "AMX", ("bf16", "fp32")),
    (set(), "baseline", ("fp32",)),
])
def test_cpu_capability_from_flags(flags, kernels, native):
    cap = cpu_capability(frozenset(flags), name="test cpu")
    assert (cap.kernels, cap.native) == (kernels, native)
    assert "fp16" in cap.why_not  # never native on a CPU
    assert ("bf16" in cap.why_not) == ("bf16" not in native)


def test_auto_takes_the_best_native_precision_and_says_why():
    amx = choose_runtime("cpu", capability=cpu_capability(frozenset(SAPPHIRE_RAPIDS), "amx cpu"))
    assert amx.dtype == torch.bfloat16 and amx.channels_last
    avx2 = choose_runtime("cpu", capability=cpu_capability(frozenset(AVX2_LAPTOP), "laptop"))
    assert avx2.dtype == torch.float32 and not avx2.channels_last
    d = avx2.describe()
    assert d["precision"] == "float32" and d["kernels"] == "AVX2" and d["native_precisions"] == ["fp32"]
    assert "AVX2" in d["precision_reason"] and "emulated" in d["not_native"]["bf16"]


def test_an_emulated_precision_is_refused_with_the_reason():
    laptop = cpu_capability(frozenset(AVX2_LAPTOP), "laptop")
    with pytest.raises(InputError, match=r"bf16 does not run natively on cpu \(laptop\): emulated.*Use auto or one of: fp32"):
        choose_runtime("cpu", "bf16", capability=laptop)
    with pytest.raises(InputError, match="fp16 does not run natively.*for GPUs"):
        choose_runtime("cpu", "fp16", capability=cpu_capability(frozenset(SAPPHIRE_RAPIDS), "amx cpu"))
    assert choose_runtime("cpu", "fp32", capability=laptop).reason == "asked for"
    with pytest.raises(InputError, match="unknown precision 'int8'"):
        choose_runtime("cpu", "int8")


def test_this_machine_gets_a_precision_it_runs_natively():
    rt = choose_runtime("cpu")
    cap = cpu_capability()
    assert rt.precision == cap.native[0]
    assert ("bf16" in cap.native) == bool({"amx_bf16", "avx512_bf16"} & cpu_flags())


def test_gpus_this_build_lacks_are_refused_and_auto_falls_back_to_the_cpu():
    """On the CPU build (CI): asking for CUDA or Apple's MPS is a clear input error, and auto
    runs on the CPU; a build with MPS picks it before the CPU."""
    if not torch.cuda.is_available():
        with pytest.raises(InputError, match="no CUDA GPU"):
            resolve_device("cuda")
        with pytest.raises(InputError, match="no CUDA GPU"):
            choose_runtime("cuda:1")
    if not mps_available():
        with pytest.raises(InputError, match="no Apple GPU"):
            choose_runtime("mps")
    want = "cuda" if torch.cuda.is_available() else "mps" if mps_available() else "cpu"
    assert resolve_device("auto") == want
    with pytest.raises(InputError, match="unknown device 'tpu'"):
        resolve_device("tpu")


def test_the_flags_come_from_cpuinfo_and_the_estimate_reads_them_the_same_way(tmp_path):
    """cpu_features is what both the backend (runtime) and Blender's estimate (run_estimate)
    read: one cpuinfo, one answer."""
    from surfacenet_addon.network import cpu_features
    from surfacenet_addon import run_estimate

    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t: Test CPU\nflags\t\t: fpu sse4_2 avx avx2 fma\n\n"
                    "processor\t: 1\nflags\t\t: fpu sse4_2 avx avx2 fma\n")
    flags = cpu_features.cpu_flags(str(info))
    assert flags == {"fpu", "sse4_2", "avx", "avx2", "fma"} and cpu_features.cpu_name(str(info)) == "Test CPU"
    assert cpu_features.kernels(flags) == "AVX2" and not cpu_features.native_bf16(flags)
    assert run_estimate.cpu_kind(str(info)) == "cpu-avx2"
    info.write_text("model name\t: AMX CPU\nflags\t\t: avx2 avx512f avx512_bf16 amx_bf16\n")
    assert run_estimate.cpu_kind(str(info)) == "cpu-amx" and cpu_features.kernels(cpu_features.cpu_flags(str(info))) == "AMX"
    info.write_text("model name\t: AMD EPYC\nflags\t\t: avx2 avx512f avx512bw avx512vl avx512dq avx512_bf16\n")
    assert run_estimate.cpu_kind(str(info)) == "cpu-avx512bf16"
    assert cpu_features.kernels(cpu_features.cpu_flags(str(info))) == "AVX512-BF16"
    assert run_estimate.default_precision("cpu-avx512bf16") == "bf16"
    assert cpu_features.cpu_flags(str(tmp_path / "absent")) == frozenset()  # no cpuinfo: nothing known, fp32
    # This machine: the estimate's kind and the runtime's choice agree.
    assert (run_estimate.cpu_kind() != "cpu-avx2") == ("bf16" in cpu_capability().native)
