"""Every kernel module compiles for an H100/H200 (sm_90) with NVRTC, which warp-lang ships, so CUDA-only
code (kernels/persistent.py) is compiled on every CI run, GPU or not. The persistent kernel must also fit
its thread block on one SM: 256 threads of at most 255 registers each fit an SM's 64K registers; more
registers per thread and its launch fails with CUDA error 701 (too many resources requested), as a
1024-thread block kernel once did on an H100. Its ``launch_bounds`` make the compiler keep to that; the
test checks it did."""

import glob
import struct

import pytest
import warp as wp

MODULES = ("persistent", "fused", "springs", "integrate", "collide", "render", "linalg")


def _nvrtc_archs():
    wp.init()
    from warp._src.context import runtime

    return getattr(runtime, "nvrtc_supported_archs", None) or set()


def register_counts(cubin: str) -> dict:
    """Registers per thread of each kernel in a cubin (the EIATTR_REGCOUNT records of its .nv.info)."""
    data = open(cubin, "rb").read()
    shoff = struct.unpack_from("<Q", data, 0x28)[0]
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", data, 0x3A)
    sections = [struct.unpack_from("<IIQQQQIIQQ", data, shoff + k * shentsize) for k in range(shnum)]
    names_at = sections[shstrndx][4]

    def cstr(offset):
        return data[offset : data.index(b"\0", offset)].decode()

    names = [cstr(names_at + s[0]) for s in sections]
    symtab, strtab = sections[names.index(".symtab")], sections[names.index(".strtab")]
    symbols = [cstr(strtab[4] + struct.unpack_from("<I", data, symtab[4] + 24 * k)[0]) for k in range(symtab[5] // 24)]
    info = sections[names.index(".nv.info")]
    body, k, counts = data[info[4] : info[4] + info[5]], 0, {}
    while k < len(body):
        fmt, attr = body[k], body[k + 1]
        if fmt == 4:  # EIFMT_SVAL: a 2-byte size, then the value
            size = struct.unpack_from("<H", body, k + 2)[0]
            value, k = body[k + 4 : k + 4 + size], k + 4 + size
        else:
            value, k = b"", k + (4 if fmt == 3 else 2)
        if attr == 0x2F:  # EIATTR_REGCOUNT: (symbol index, registers)
            symbol, registers = struct.unpack("<II", value)
            counts[symbols[symbol]] = registers
    return counts


@pytest.mark.skipif(90 not in _nvrtc_archs(), reason="this warp-lang build has no NVRTC for sm_90")
def test_kernels_compile_for_cuda_and_the_persistent_kernel_fits(tmp_path):
    import importlib

    from cloth_warp.kernels import persistent

    saved = []
    launches = [(persistent.simulate_frame_persistent, persistent.PERSISTENT_THREADS)]
    for kernel, threads in launches:
        saved.append((kernel.module.options, kernel.module.options.get("block_dim")))
        kernel.module.options["block_dim"] = threads  # as the simulator launches them
    try:
        for name in MODULES:
            wp.compile_aot_module(importlib.import_module(f"cloth_warp.kernels.{name}"), arch=90,
                                  module_dir=str(tmp_path), use_ptx=False)  # fmt: skip
    finally:
        for options, value in saved:
            options["block_dim"] = value
    counts = {}
    for cubin in glob.glob(str(tmp_path / "*.cubin")):
        counts.update(register_counts(cubin))
    for kernel, threads in launches:
        regs = [v for k, v in counts.items() if k.startswith(kernel.key)]
        assert len(regs) == 1, sorted(counts)
        # The persistent kernel needs one whole block resident on every SM it uses (its grid barrier).
        assert 0 < regs[0] <= 65536 // threads, (kernel.key, regs[0])
    assert any(k.startswith("step_gather") for k in counts)
