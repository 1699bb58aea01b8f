"""Facts about the machine a figure was measured on: CPU model, instruction-set levels, cores, versions.

Every speed figure in this project is quoted with these (``comet-tracker bench``, the benchmarks,
the model cards), because the CPUs our users have differ by 3x or more for the same model.
"""
from __future__ import annotations

import os
import platform
from typing import Any, Optional

__all__ = ["cpu_model", "cpu_isa", "usable_cores", "system_info"]


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux), for reports and model cards."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def _cpu_flags() -> set[str]:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.lower().startswith(("flags", "features")):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def cpu_isa(flags: Optional[set[str]] = None) -> dict[str, str]:
    """The vector instruction-set level of this CPU and of each runtime that runs our model.

    ``hardware``: ``amx`` / ``avx512`` / ``avx2`` / ``sse`` (x86) or ``neon`` / the machine name,
    from the CPU flags. ``torch``: the level ATen dispatches its kernels to (lowered by
    ``ATEN_CPU_CAPABILITY``); ``onednn``: ``ONEDNN_MAX_CPU_ISA`` if set (oneDNN's cap for torch's
    convolutions); ``onnxruntime``: it has no such switch and always uses the hardware level, so an
    AVX2 emulation on an AVX-512 machine is partial (the backbone and the head's test stream still
    run AVX-512 kernels there). ``int8_dot``: the CPU's 8-bit dot-product instructions (``vnni`` for
    AVX512-VNNI / AVX-VNNI, ``dotprod`` on ARM, else ``none``), which decide how much the int8 backbone
    (``backbone_precision = "int8"``) gains.
    """
    f = _cpu_flags() if flags is None else set(flags)
    if {"amx_tile", "amx_bf16", "amx_int8"} & f:
        hw = "amx"
    elif "avx512f" in f:
        hw = "avx512"
    elif "avx2" in f:
        hw = "avx2"
    elif {"sse4_2", "sse2"} & f:
        hw = "sse"
    elif {"asimd", "neon"} & f:
        hw = "neon"
    else:
        hw = platform.machine() or "unknown"
    import torch

    try:
        aten = str(torch.backends.cpu.get_cpu_capability()).lower()
    except Exception:  # an old torch
        aten = "unknown"
    return {
        "hardware": hw,
        "torch": aten,
        "onednn": os.environ.get("ONEDNN_MAX_CPU_ISA", "").lower() or "hardware",
        "onnxruntime": f"{hw} (no switch)",
        "int8_dot": "vnni" if {"avx512_vnni", "avx_vnni"} & f else "dotprod" if "asimddp" in f else "none",
    }


def usable_cores() -> int:
    """CPU cores this process may run on (affinity), else the logical core count."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def system_info() -> dict[str, Any]:
    """CPU model, core counts, load average and library versions, for the report header."""
    import cv2
    import torch

    try:
        import onnxruntime as ort

        ort_version = ort.__version__
    except Exception:  # not installed or broken
        ort_version = "not installed"
    try:
        load = tuple(round(v, 2) for v in os.getloadavg())
    except (AttributeError, OSError):
        load = None
    return {
        "cpu": cpu_model(),
        "isa": cpu_isa(),
        "logical_cores": os.cpu_count() or 1,
        "usable_cores": usable_cores(),
        "load_average": load,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "onnxruntime": ort_version,
        "opencv": cv2.__version__,
        "platform": platform.platform(),
    }
