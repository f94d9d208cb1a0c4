"""Every kernel module compiles for an H100/H200 (sm_90) with NVRTC, which warp-lang ships, so the CUDA
build of every kernel is compiled on every CI run, GPU or not, and the CUDA default kernel's register use
is checked (a 1024-thread block kernel once failed on an H100 with CUDA error 701, too many resources
requested): the default kernel's modules are assembled to cubins for their register counts, the others
compiled to PTX (NVRTC's whole compile but the assembler, which the driver runs when it loads them). Alone, on a
2-core machine with an empty cache: 48 s, where assembling every module (the CPU's serial frames too) took 69 s."""

import os
import struct

import pytest
import warp as wp


def kernel_modules() -> list:
    """Every module of ``cloth_warp.kernels`` (subpackages too) that defines a kernel, but those only the CPU device
    builds (``CPU_ONLY = True``: one-thread frames); modules of functions and structs only are compiled inside the
    kernels that use them. Found, not listed: a new kernel module is compiled without anyone adding it here."""
    import importlib
    import pkgutil

    import cloth_warp.kernels as package

    found = []
    for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
        module = importlib.import_module(info.name)
        defines = any(isinstance(v, wp.Kernel) and v.func.__module__ == info.name for v in vars(module).values())
        if defines and not getattr(module, "CPU_ONLY", False):
            found.append(module)
    return found


def test_kernel_modules_are_found():
    names = {m.__name__.rsplit(".", 1)[-1] for m in kernel_modules()}
    # Those the solvers and passes launch on CUDA; the CPU's one-thread implicit frames are not among them.
    assert {"springs", "collide", "mesh_query", "implicit", "strain", "self_collide"} <= names, names
    assert "implicit_serial" not in names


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
def test_kernels_compile_for_cuda():
    from cloth_warp.kernels.verlet import stage_kernel, step_gather_kernel, substep_stages

    modules = kernel_modules()
    # The atomic solver's stages (a module each, made by a factory): springs, wind, particles. (The serial frame,
    # frame_serial_kernel, is the CPU's alone, as the implicit solver's one-thread frames.)
    stages = {s for layout in ("grid", "springs") for s in substep_stages(layout, bending=True, aero=True)}
    modules += list({stage_kernel(s).module.name: stage_kernel(s).module for s in stages}.values())
    # The CUDA default kernel, one module per variant (made by a factory), to cubins for its registers.
    variants = [("grid", True, False), ("rows", True, False), ("grid", False, True), ("rows", True, True)]
    gathers = [step_gather_kernel(*v).module for v in variants]
    # Into Warp's kernel cache, under each module's hash, as every kernel: a module compiles once, and again only
    # when it changes (into a temporary folder every module took minutes of NVRTC on each run of the suite). The PTX
    # is this check's alone: a GPU run builds and caches its own cubins.
    ptx = [path for module in modules for path in wp.compile_aot_module(module, arch=90, use_ptx=True)]
    cubins = [path for module in gathers for path in wp.compile_aot_module(module, arch=90, use_ptx=False)]
    assert len(ptx) == len(modules) and len(cubins) == len(gathers), (ptx, cubins)
    for path in ptx:
        assert str(path).endswith(".ptx") and os.path.getsize(path) > 0, path
    counts = {}
    for cubin in cubins:
        assert str(cubin).endswith(".cubin") and os.path.isfile(cubin), cubin
        counts.update(register_counts(str(cubin)))
    gather = {k: v for k, v in counts.items() if "step_gather" in k and k.endswith("forward")}
    assert len(gather) == 4, sorted(counts)  # grid and rows, with and without the bending operator
    # The CUDA default kernel keeps to 64 registers a thread: 2048 resident threads an SM (full occupancy on
    # sm_90), which hides its neighbour loads' latency; the spring model's two variants are checked (the
    # bending variants' counts are printed for the record).
    plain = [step_gather_kernel(*v).module.name for v in variants[:2]]
    for name, registers in gather.items():
        print(name, registers)
        if any(p in name for p in plain):
            assert 0 < registers <= 64, (name, registers)
