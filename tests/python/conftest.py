"""Shared fixtures of the Python module's tests: the CLI beside the module, one tiny bank.

Every test compares the module with the `pwmerge` command built with it (PWMERGE_CLI, set by
CTest), or with values computed here with numpy from the files on disk.
"""
import json
import os
import struct
import subprocess

import numpy as np
import pytest

CLI = os.environ.get("PWMERGE_CLI", "pwmerge")


def run_cli(*args, check=True):
    """Runs the pwmerge command; returns (exit code, stdout, stderr)."""
    done = subprocess.run([CLI, *map(str, args)], capture_output=True, text=True)
    if check and done.returncode != 0:
        raise AssertionError(f"pwmerge {' '.join(map(str, args))} failed ({done.returncode}): {done.stderr}")
    return done.returncode, done.stdout, done.stderr


def cli_json(*args):
    return json.loads(run_cli(*args, "--json")[1])


DTYPES = {"F32": np.float32, "F16": np.float16, "F64": np.float64, "BF16": np.uint16, "U8": np.uint8,
          "BOOL": np.bool_, "I64": np.int64}


def read_safetensors(path):
    """name -> numpy array (bf16 as float32), read with numpy alone (the format: 8-byte header
    length, JSON header, data)."""
    with open(path, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(n))
        data = f.read()
    out = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        begin, end = info["data_offsets"]
        array = np.frombuffer(data[begin:end], dtype=DTYPES[info["dtype"]]).reshape(info["shape"])
        if info["dtype"] == "BF16":
            array = (array.astype(np.uint32) << 16).view(np.float32)
        out[name] = array
    return out


def write_safetensors(path, tensors):
    """tensors: name -> (safetensors dtype name, numpy array of that layout)."""
    header, blobs, offset = {}, [], 0
    for name, (dtype, array) in tensors.items():
        blob = np.ascontiguousarray(array).tobytes()
        header[name] = {"dtype": dtype, "shape": list(array.shape), "data_offsets": [offset, offset + len(blob)]}
        blobs.append(blob)
        offset += len(blob)
    text = json.dumps(header).encode()
    text += b" " * (-len(text) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(text)) + text + b"".join(blobs))


def to_bf16_bits(array):
    """float32 -> bfloat16 bits, round to nearest even (what pwmerge's encoder does)."""
    bits = np.ascontiguousarray(array, dtype=np.float32).view(np.uint32)
    return ((bits + np.uint32(0x7FFF) + ((bits >> 16) & np.uint32(1))) >> 16).astype(np.uint16)


@pytest.fixture(scope="session")
def bank(tmp_path_factory):
    """The tiny GR00T N1.5 bank: 4 experts, a bf16 base and 12 routing episodes."""
    folder = tmp_path_factory.mktemp("bank") / "bank"
    run_cli("synth", "--profile", "gr00t-n1.5-tiny", "--experts", 4, "--contexts", 12, "--seed", 5, "--out", folder)
    return folder


def tree_bytes(folder):
    """relative path -> bytes of every file under folder."""
    out = {}
    for root, _, files in os.walk(folder):
        for name in files:
            path = os.path.join(root, name)
            with open(path, "rb") as f:
                out[os.path.relpath(path, folder)] = f.read()
    return out
