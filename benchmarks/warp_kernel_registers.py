"""Registers, stack and spills of a Warp module's CUDA kernels, built with NVRTC on a machine without a GPU.

    python benchmarks/warp_kernel_registers.py [--module sim.raycast_depth.heightfield_raycast] [--rev REV ...]
        [--arch 90] [--kernel SUBSTRING] [--out FILE]

Compiles the module (as ``wp.compile_aot_module`` does for a GPU host: Warp's NVRTC, the module's own options, its
default block size) for ``sm_<arch>`` and reads, per kernel, from the cubin's ELF: the register count
(``EIATTR_REGCOUNT``, else the ``.text.<kernel>`` section's ``sh_info >> 24``), the code size and the
``EIATTR_FRAME_SIZE`` / ``MIN_STACK_SIZE`` / ``MAX_STACK_SIZE`` attributes; and, if ``ptxas`` is on the PATH, its
``-v`` report (registers, stack frame, spill stores / loads) for the module's PTX from the same NVRTC (the PTX ISA
version lowered to the one that ptxas accepts when it is older; its register count can differ from the cubin's).
``--rev REV``: also the module's file as of git revision REV, imported next to the current versions of its package's
other files (for old / new comparisons). One JSON document (per version: commit, kernels) to stdout or ``--out``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import re
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# EIATTR codes of the .nv.info sections (values are (symbol index, u32) pairs)
EIATTR = {0x11: "frame_size", 0x12: "min_stack_size", 0x23: "max_stack_size", 0x2F: "regcount"}


def elf_sections(data: bytes) -> dict[str, dict]:
    """Sections of an ELF64 little-endian file: name -> {index, type, link, info, data}."""
    if data[:4] != b"\x7fELF" or data[4] != 2 or data[5] != 1:
        raise ValueError("not a 64-bit little-endian ELF file")
    shoff = struct.unpack_from("<Q", data, 0x28)[0]
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", data, 0x3A)
    heads = [struct.unpack_from("<IIQQQQIIQQ", data, shoff + k * shentsize) for k in range(shnum)]
    names = data[heads[shstrndx][4] : heads[shstrndx][4] + heads[shstrndx][5]]
    out = {}
    for k, (name, typ, _flags, _addr, offset, size, link, info, _align, _entsize) in enumerate(heads):
        label = names[name : names.index(b"\0", name)].decode()
        out[label] = {"index": k, "type": typ, "link": link, "info": info, "data": data[offset : offset + size]}
    return out


def symbol_names(sections: dict[str, dict]) -> list[str]:
    """Names of the ``.symtab`` entries, in order."""
    symtab = sections.get(".symtab")
    if symtab is None:
        return []
    strtab = next(s["data"] for s in sections.values() if s["index"] == symtab["link"])
    offsets = [struct.unpack_from("<I", symtab["data"], k * 24)[0] for k in range(len(symtab["data"]) // 24)]
    return [strtab[o : strtab.index(b"\0", o)].decode() for o in offsets]


def nv_info_attributes(blob: bytes, symbols: list[str]) -> dict[tuple[str, str], int]:
    """``{(kernel, attribute): value}`` of the EIATTR entries in one ``.nv.info*`` section that name a symbol."""
    out = {}
    p = 0
    while p + 2 <= len(blob):
        fmt, attr = blob[p], blob[p + 1]
        p += 2
        if fmt == 0x01:  # no value
            continue
        if fmt == 0x02:  # byte
            p += 1
            continue
        if fmt == 0x03:  # half word
            p += 2
            continue
        size = struct.unpack_from("<H", blob, p)[0]
        payload = blob[p + 2 : p + 2 + size]
        p += 2 + size
        if attr in EIATTR and size == 8:
            sym, value = struct.unpack("<II", payload)
            if sym < len(symbols):
                out[(symbols[sym], EIATTR[attr])] = value
    return out


def cubin_kernels(cubin: bytes) -> dict[str, dict]:
    """Per kernel (``.text.<name>`` section): registers, code bytes and the EIATTR stack attributes (bytes)."""
    sections = elf_sections(cubin)
    symbols = symbol_names(sections)
    attrs = {}
    for name, sec in sections.items():
        if name.startswith(".nv.info"):
            attrs.update(nv_info_attributes(sec["data"], symbols))
    out = {}
    for name, sec in sections.items():
        if not name.startswith(".text."):
            continue
        kernel = name[len(".text.") :]
        entry = {"registers": attrs.get((kernel, "regcount"), sec["info"] >> 24), "code_bytes": len(sec["data"])}
        for attr in ("frame_size", "min_stack_size", "max_stack_size"):
            if (kernel, attr) in attrs:
                entry[attr] = attrs[(kernel, attr)]
        out[kernel] = entry
    return out


def parse_ptxas_report(text: str) -> dict[str, dict]:
    """``ptxas -v`` output -> per entry function: registers, stack_frame, spill_stores, spill_loads (bytes)."""
    out: dict[str, dict] = {}
    entry = prop = None
    for line in text.splitlines():
        m = re.search(r"Compiling entry function '(\w+)'", line)
        if m:
            entry = m.group(1)
            out[entry] = {}
        m = re.search(r"Function properties for (\w+)", line)
        if m:
            prop = m.group(1)
        m = re.search(r"(\d+) bytes stack frame, (\d+) bytes spill stores, (\d+) bytes spill loads", line)
        if m and entry is not None and prop == entry:
            out[entry].update(stack_frame=int(m[1]), spill_stores=int(m[2]), spill_loads=int(m[3]))
        m = re.search(r"Used (\d+) registers", line)
        if m and entry is not None:
            out[entry]["registers"] = int(m[1])
    return out


def ptxas_report(ptx: str, arch: int, workdir: Path) -> dict:
    """``ptxas -v -arch=sm_<arch>`` on the PTX text: ``{"ptxas": version line, "kernels": {...}}`` or an error."""
    exe = shutil.which("ptxas")
    if exe is None:
        return {"error": "ptxas not on the PATH"}
    lines = subprocess.run([exe, "--version"], capture_output=True, text=True).stdout.splitlines()
    version = [line.strip() for line in lines if "release" in line][:1]
    src = workdir / "module.ptx"
    for _ in range(2):
        src.write_text(ptx)
        cmd = [exe, f"-arch=sm_{arch}", "-v", str(src), "-o", str(workdir / "ptxas.cubin")]
        run = subprocess.run(cmd, capture_output=True, text=True)
        m = re.search(r"current version is '(\d+\.\d+)'", run.stderr)
        if run.returncode == 0 or m is None:
            break
        ptx = re.sub(r"^\.version \d+\.\d+", f".version {m.group(1)}", ptx, count=1, flags=re.M)
    if run.returncode != 0:
        return {"error": run.stderr.strip().splitlines()[-1:] or ["ptxas failed"], "ptxas": version}
    return {"ptxas": version[0] if version else "", "kernels": parse_ptxas_report(run.stdout + run.stderr)}


def compile_module(module_name: str, arch: int, workdir: Path) -> tuple[bytes, str, dict]:
    """(cubin bytes, PTX text, build options) of Warp module ``module_name`` for ``sm_<arch>``."""
    import warp as wp

    module = wp.get_module(module_name)
    options = {k: module.options[k] for k in ("block_dim", "mode", "fast_math", "lineinfo", "enable_backward")}
    options["mode"] = options["mode"] or wp.config.mode
    cubin = wp.compile_aot_module(module, arch=arch, module_dir=workdir / "cubin", use_ptx=False)[0]
    ptx = wp.compile_aot_module(module, arch=arch, module_dir=workdir / "ptx", use_ptx=True)[0]
    return Path(cubin).read_bytes(), Path(ptx).read_text().replace("\0", ""), options


def git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, check=True).stdout


def import_revision(module_name: str, rev: str, workdir: Path) -> str:
    """Import ``module_name``'s file as of git ``rev`` as ``_rev_<rev>.<file stem>`` next to the current versions of
    its package's other files; returns the new module's name."""
    spec = importlib.util.find_spec(module_name)
    if spec is None or spec.origin is None:
        raise ValueError(f"no module {module_name}")
    path = Path(spec.origin)
    pkg = workdir / "revs" / f"_rev_{re.sub(r'[^0-9A-Za-z_]', '_', rev)}"
    shutil.copytree(path.parent, pkg, ignore=shutil.ignore_patterns("__pycache__"))
    (pkg / path.name).write_text(git("show", f"{rev}:{path.relative_to(ROOT).as_posix()}"))
    sys.path.insert(0, str(pkg.parent))
    name = f"{pkg.name}.{path.stem}"
    importlib.import_module(name)
    return name


def measure(module_name: str, arch: int, workdir: Path, kernel_filter: str | None) -> dict:
    cubin, ptx, options = compile_module(module_name, arch, workdir)
    report = ptxas_report(ptx, arch, workdir)
    kernels = {}
    for name, entry in cubin_kernels(cubin).items():
        if kernel_filter and kernel_filter not in name:
            continue
        if name in report.get("kernels", {}):
            entry["ptxas"] = report["kernels"][name]
        kernels[name] = entry
    out = {"module": module_name, "options": options, "kernels": kernels}
    out["ptxas"] = report.get("ptxas", report.get("error"))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--module", default="sim.raycast_depth.heightfield_raycast", help="Python module of the kernels")
    p.add_argument("--rev", action="append", default=[], help="also the module's file at this git revision")
    p.add_argument("--arch", type=int, default=90, help="CUDA compute capability x 10 (90: H100 / H200)")
    p.add_argument("--kernel", default=None, help="only kernels whose name contains this")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    import warp as wp

    from sim.runtime import quiet_warp

    quiet_warp()
    wp.init()
    import warp._src.context as wp_context

    if args.arch not in (wp_context.runtime.nvrtc_supported_archs or ()):
        print(f"warp_kernel_registers.py: this Warp build's NVRTC cannot target sm_{args.arch}", file=sys.stderr)
        return 2
    try:
        importlib.import_module(args.module)
    except ImportError as err:
        print(f"warp_kernel_registers.py: --module {args.module}: {err}", file=sys.stderr)
        return 2
    origin = importlib.util.find_spec(args.module).origin
    head = git("log", "-1", "--format=%h", "--", origin).strip()  # the last commit of the module's file
    dirty = bool(git("status", "--porcelain", "--", origin).strip())
    result = {
        "command": "python benchmarks/warp_kernel_registers.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "date": time.strftime("%Y-%m-%d"),
        "arch": f"sm_{args.arch}",
        "nvrtc": ".".join(map(str, wp_context.runtime.toolkit_version or ())),
        "warp": wp.__version__,
        "versions": {},
    }
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for rev in args.rev:
            try:
                name = import_revision(args.module, rev, work)
            except (subprocess.CalledProcessError, ValueError) as err:
                why = (err.stderr or "").strip() if isinstance(err, subprocess.CalledProcessError) else str(err)
                print(f"warp_kernel_registers.py: --rev {rev}: {why}", file=sys.stderr)
                return 2
            commit = git("rev-parse", "--short", rev).strip()
            result["versions"][rev] = {"commit": commit, **measure(name, args.arch, work / rev, args.kernel)}
        label = "working tree" if dirty else head
        result["versions"][label] = {
            "commit": head + (" + uncommitted changes" if dirty else ""),
            **measure(args.module, args.arch, work / "head", args.kernel),
        }
    text = json.dumps(result, indent=1)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
