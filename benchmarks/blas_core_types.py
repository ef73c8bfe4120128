"""Is the collected data set the same under every OpenBLAS kernel? One collection per core type.

Usage: python benchmarks/blas_core_types.py [--core-types Haswell,SkylakeX,Zen]
           [--objects mustard_bottle,cracker_box] [--episodes 2] [--out-dir /tmp/blas_core_types]

Runs ``cnvae-suite collect`` once per core type, each in its own process with
``OPENBLAS_CORETYPE`` set (numpy's OpenBLAS reads it when it loads), checks with threadpoolctl that
the kernel was taken, and compares every array of the data sets byte for byte against the first.
Prints one line per core type and, where arrays differ, the largest difference per array. Exits 1
when any array differs.

Run it as a script, never from the tests: this machine sets OPENBLAS_CORETYPE on some processors
because older OpenBLAS builds compute wrong results or crash there; a kernel the processor lacks
(SkylakeX without AVX-512) is skipped with a line.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np

KERNEL_PROBE = ("import json, numpy, threadpoolctl; print(json.dumps([p.get('architecture') "
                "for p in threadpoolctl.threadpool_info() if p.get('user_api') == 'blas']))")


def taken_kernel(core_type: str) -> str | None:
    """The kernel numpy's OpenBLAS runs under OPENBLAS_CORETYPE=core_type (None: none reported)."""
    env = {**os.environ, "OPENBLAS_CORETYPE": core_type}
    done = subprocess.run([sys.executable, "-c", KERNEL_PROBE], env=env, capture_output=True, text=True, check=True)
    kernels = json.loads(done.stdout)
    return kernels[0] if kernels else None


def collect(core_type: str, out: Path, objects: str, episodes: int) -> None:
    """``cnvae-suite collect`` into ``out`` with numpy's OpenBLAS on ``core_type``."""
    env = {**os.environ, "OPENBLAS_CORETYPE": core_type, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    command = [sys.executable, "-m", "cnvae_suite", "collect", "--data-out", str(out), "--objects", objects,
               "--episodes", str(episodes), "--workers", "1", "--no-progress", "--overwrite"]
    subprocess.run(command, env=env, check=True, stdout=subprocess.DEVNULL)


def arrays(path: Path) -> dict[str, np.ndarray]:
    """Every dataset of an HDF5 file by its path."""
    found: dict[str, np.ndarray] = {}
    with h5py.File(path, "r") as handle:
        handle.visititems(lambda name, item: found.__setitem__(name, item[()]) if isinstance(item, h5py.Dataset) else None)
    return found


def differences(reference: dict[str, np.ndarray], other: dict[str, np.ndarray]) -> dict[str, str]:
    """Array path -> how it differs (missing, shape, or the largest absolute difference)."""
    found = {}
    for name in sorted(set(reference) | set(other)):
        a, b = reference.get(name), other.get(name)
        if a is None or b is None:
            found[name] = "missing"
        elif a.shape != b.shape or a.dtype != b.dtype:
            found[name] = f"shape/dtype {a.shape} {a.dtype} vs {b.shape} {b.dtype}"
        elif a.tobytes() != b.tobytes():
            if a.dtype.kind in "fiu":
                found[name] = f"max |diff| {np.max(np.abs(a.astype(np.float64) - b.astype(np.float64))):.3g}"
            else:
                found[name] = "bytes differ"
    return found


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--core-types", default="Haswell,SkylakeX,Zen")
    parser.add_argument("--objects", default="mustard_bottle,cracker_box")
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--out-dir", type=Path, default=Path("/tmp/blas_core_types"))
    args = parser.parse_args()
    args.out_dir.mkdir(parents=True, exist_ok=True)
    reference: dict[str, np.ndarray] | None = None
    reference_name, failed = None, False
    for core_type in [c.strip() for c in args.core_types.split(",") if c.strip()]:
        kernel = taken_kernel(core_type)
        if kernel is None or kernel.lower() != core_type.lower():
            print(f"{core_type}: skipped (OpenBLAS runs {kernel!r} here)")
            continue
        out = args.out_dir / f"collect_{core_type}.hdf5"
        collect(core_type, out, args.objects, args.episodes)
        data = arrays(out)
        if reference is None:
            reference, reference_name = data, core_type
            print(f"{core_type}: reference, {len(data)} arrays, {sum(a.nbytes for a in data.values())} bytes")
            continue
        diff = differences(reference, data)
        failed |= bool(diff)
        print(f"{core_type}: {'byte-identical to ' + reference_name if not diff else f'{len(diff)} arrays differ from ' + reference_name}")
        for name, how in diff.items():
            print(f"  {name}: {how}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
