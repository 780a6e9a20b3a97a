#!/usr/bin/python3
"""TIES the way the Python peers compute it, for pwmerge's speed comparisons (issue 13).

Two peers, both on the bank `pwmerge synth` writes (a sharded safetensors base and PEFT adapter
folders), both folded into a bf16 checkpoint with the base's shards:

  --space weight  the dense path of PEFT's `add_weighted_adapter(combination_type="ties")` and
                  mergekit's TIES: every expert's update B A * scale as a dense m x n matrix,
                  each trimmed to its top `density` fraction by magnitude, a sign elected per
                  entry from the sum ("total" in PEFT, "mass" in pwmerge), the agreeing entries
                  averaged.
  --space core    the same operator in Core Space (Panariello et al. 2025) with numpy's LAPACK
                  SVDs: bases from the stacked B's and A's, one R x R core per expert, TIES on
                  the cores, the result mapped back.

Float32 updates as PEFT forms them, float64 bases. Only numpy (Debian's python3-numpy) is used.
With --check DIR (best with --f32 on both sides) the result is compared with a pwmerge checkpoint of the same method, so the
timing is of a computation known to be the same merge. This is a benchmark helper, not part of
pwmerge; it is not run by the tests.

  bench/peer_ties.py --space weight --base BANK/base --experts-dir BANK/experts --out OUT [--check PWMERGE_OUT]
"""
import argparse
import json
import os
import struct
import sys
import time

import numpy as np

DTYPES = {"F32": np.float32, "F16": np.float16, "BF16": np.uint16, "F64": np.float64}


def read_header(path):
    with open(path, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(n))
    header.pop("__metadata__", None)
    return header, 8 + n


def load_tensors(path):
    """name -> float32 array (or the raw array for other dtypes), memory-mapped read-only."""
    header, data_start = read_header(path)
    raw = np.memmap(path, dtype=np.uint8, mode="r")
    out = {}
    for name, info in header.items():
        begin, end = info["data_offsets"]
        array = raw[data_start + begin:data_start + end].view(DTYPES[info["dtype"]]).reshape(info["shape"])
        out[name] = (info["dtype"], array)
    return out


def to_f32(dtype, array):
    if dtype == "BF16":
        return (array.astype(np.uint32) << 16).view(np.float32)
    return array.astype(np.float32)


def to_bf16(array):
    """Round to nearest even, as torch's .to(torch.bfloat16) does (finite inputs)."""
    bits = np.ascontiguousarray(array, dtype=np.float32).view(np.uint32)
    rounded = bits + np.uint32(0x7FFF) + ((bits >> 16) & np.uint32(1))
    return (rounded >> 16).astype(np.uint16)


def load_experts(experts_dir):
    experts = []
    for name in sorted(os.listdir(experts_dir)):
        folder = os.path.join(experts_dir, name)
        config = json.load(open(os.path.join(folder, "adapter_config.json")))
        if config.get("rank_pattern") or config.get("alpha_pattern"):
            sys.exit(f"{folder}: rank_pattern / alpha_pattern are not handled by this peer")
        r, alpha = config["r"], config["lora_alpha"]
        scale = alpha / (r ** 0.5 if config.get("use_rslora") else r)
        tensors = load_tensors(os.path.join(folder, "adapter_model.safetensors"))
        factors = {}
        for key, (dtype, array) in tensors.items():
            for side in ("lora_A", "lora_B"):
                marker = f".{side}.weight"
                if key.endswith(marker):
                    module = key[len("base_model.model."):-len(marker)]
                    factors.setdefault(module, {})[side] = to_f32(dtype, array)
        experts.append((scale, factors))
    return experts


def trim(update, density):
    """PEFT's magnitude_based_pruning: keep the int(density * numel) largest magnitudes."""
    flat = update.reshape(-1)
    k = int(density * flat.size)
    kept = np.zeros_like(flat)
    if k > 0:
        top = np.argpartition(np.abs(flat), flat.size - k)[flat.size - k:]
        kept[top] = flat[top]
    return kept.reshape(update.shape)


def ties(tensors, density):
    """tensors: [K, ...] float. Trim, elect the sign of the sum, average the agreeing entries."""
    trimmed = np.stack([trim(t, density) for t in tensors])
    elected = np.sign(trimmed.sum(axis=0))
    agree = np.sign(trimmed) == elected
    agree &= trimmed != 0
    total = np.where(agree, trimmed, 0).sum(axis=0)
    count = agree.sum(axis=0)
    return total / np.maximum(count, 1)


def merge_weight(updates_b, updates_a, density):
    dense = np.stack([b @ a for b, a in zip(updates_b, updates_a)])  # K x m x n, float32
    return ties(dense, density)


def merge_core(updates_b, updates_a, density):
    stack_b = np.concatenate([b.astype(np.float64) for b in updates_b], axis=1)  # m x R
    stack_a = np.concatenate([a.astype(np.float64) for a in updates_a], axis=0)  # R x n
    u_b = np.linalg.svd(stack_b, full_matrices=False)[0]
    v_a = np.linalg.svd(stack_a, full_matrices=False)[2].T
    cores = np.stack([(u_b.T @ b) @ (a @ v_a) for b, a in zip(updates_b, updates_a)])
    return (u_b @ ties(cores, density)) @ v_a.T


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--space", choices=("weight", "core"), required=True)
    parser.add_argument("--base", required=True)
    parser.add_argument("--experts-dir", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--density", type=float, default=0.2)
    parser.add_argument("--lambda", dest="lam", type=float, default=1.0)
    parser.add_argument("--f32", action="store_true", help="write merged weights as F32 (pwmerge's --dtype f32)")
    parser.add_argument("--check", help="a pwmerge checkpoint of the same merge to compare with")
    args = parser.parse_args()
    if os.path.exists(args.out):
        sys.exit(f"{args.out}: exists")

    start = time.monotonic()
    experts = load_experts(args.experts_dir)
    merge = merge_weight if args.space == "weight" else merge_core
    index = json.load(open(os.path.join(args.base, "model.safetensors.index.json")))
    shards = sorted(set(index["weight_map"].values()))
    os.makedirs(args.out)
    modules = set(experts[0][1])
    merged_count = 0
    for shard in shards:
        tensors = load_tensors(os.path.join(args.base, shard))
        header, blobs, offset = {}, [], 0
        for name in sorted(tensors):
            dtype, array = tensors[name]
            module = name[:-len(".weight")] if name.endswith(".weight") else None
            if module in modules:
                updates_b = [scale * f[module]["lora_B"] for scale, f in experts]
                updates_a = [f[module]["lora_A"] for _, f in experts]
                update = merge(updates_b, updates_a, args.density)
                weight = (to_f32(dtype, array) + np.float32(args.lam) * update.astype(np.float32)).astype(np.float32)
                if args.f32:
                    array, dtype = weight, "F32"
                else:
                    array = to_bf16(weight) if dtype == "BF16" else weight.astype(array.dtype)
                merged_count += 1
            blob = np.ascontiguousarray(array).tobytes()
            header[name] = {"dtype": dtype, "shape": list(array.shape), "data_offsets": [offset, offset + len(blob)]}
            blobs.append(blob)
            offset += len(blob)
        header_bytes = json.dumps(header, separators=(",", ":")).encode()
        header_bytes += b" " * (-len(header_bytes) % 8)
        with open(os.path.join(args.out, shard), "wb") as f:
            f.write(struct.pack("<Q", len(header_bytes)))
            f.write(header_bytes)
            for blob in blobs:
                f.write(blob)
            f.flush()
            os.fsync(f.fileno())
    elapsed = time.monotonic() - start
    print(f"peer TIES ({args.space} space): {merged_count} modules merged into {len(shards)} shards in {elapsed:.1f} s")

    if args.check:
        loaded = {}

        def tensor(folder, shard, name):
            path = os.path.join(folder, shard)
            if path not in loaded:
                loaded[path] = load_tensors(path)
            return to_f32(*loaded[path][name])

        theirs = json.load(open(os.path.join(args.check, "model.safetensors.index.json")))["weight_map"]
        worst = 0.0
        for name, shard in index["weight_map"].items():
            if not name.endswith(".weight") or name[:-len(".weight")] not in modules:
                continue
            base = tensor(args.base, shard, name)
            ours, other = tensor(args.out, shard, name), tensor(args.check, theirs[name], name)
            scale = max(float(np.abs(other - base).max()), 1e-30)
            worst = max(worst, float(np.abs(ours - other).max()) / scale)
        print(f"largest difference from {args.check}, relative to the merged update's largest entry: {worst:.3g}")

if __name__ == "__main__":
    main()
