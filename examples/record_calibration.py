#!/usr/bin/env python3
"""Record SSR-Merge calibration inputs from a running policy and write them for pwmerge.

The file format (formats/include/pwmerge/formats/calibration.h) is plain safetensors:

    calib.<module>.<expert>   [tokens, d_in]   F32 / F16 (BF16 and F64 are read too)

where <module> is the base module name (e.g. action_head.model.transformer_blocks.0.attn1.to_k)
and <expert> the expert folder's base name (e.g. expert-00). Rows of the same (module, expert)
in several files add up, so a runtime never has to hold more than one flush of activations:
flush after every few episodes and give `pwmerge calib reduce` all the files.

This script needs only numpy to write files; the hooks need PyTorch (any module with
register_forward_pre_hook). It is an example, not run by CI.

GR00T N1.5 recipe (one pass per expert, as the SSR-Merge code does):

    import torch
    from peft import PeftModel
    from record_calibration import CalibrationRecorder

    for expert_dir in sorted(glob.glob("experts/*")):
        policy = load_gr00t_policy("nvidia/GR00T-N1.5-3B")            # your loader
        policy.model = PeftModel.from_pretrained(policy.model, expert_dir).merge_and_unload()
        recorder = CalibrationRecorder(policy.model, modules=adapted_modules(expert_dir),
                                       expert=os.path.basename(expert_dir), out_dir="calib")
        for episode in successful_episodes(expert_dir, count=5):     # the paper: 5 trajectories
            for obs in sample_states(episode, count=10):              # x 10 states each
                with torch.no_grad():
                    policy.get_action(obs)
            recorder.flush()                                          # calib/expert-00-0000.safetensors, ...
        recorder.close()

    # then:  pwmerge calib reduce --experts-dir experts --raw calib/*.safetensors --out stats.safetensors
    #        pwmerge static --method ssr --calib stats.safetensors --base BASE --experts-dir experts --out merged

Run with --demo MODULE:WIDTH ... --experts e1 e2 to write random inputs in the format (for
trying the pipeline without a policy).
"""

import argparse
import json
import os
import struct

import numpy as np

_DTYPES = {np.dtype("float32"): "F32", np.dtype("float16"): "F16", np.dtype("float64"): "F64"}


def write_safetensors(path, tensors, metadata=None):
    """Writes {name: 2-D numpy array} in the safetensors layout, atomically (rename).

    Layout: 8-byte little-endian header length N, N bytes of JSON (padded with spaces so the
    data starts at a multiple of 8), then the tensors' little-endian bytes back to back.
    """
    header = {}
    if metadata:
        header["__metadata__"] = {str(k): str(v) for k, v in metadata.items()}
    offset = 0
    blobs = []
    for name in sorted(tensors):
        array = np.ascontiguousarray(tensors[name])
        if array.dtype not in _DTYPES:
            array = array.astype(np.float32)
        data = array.astype(array.dtype.newbyteorder("<"), copy=False).tobytes()
        header[name] = {"dtype": _DTYPES[array.dtype], "shape": list(array.shape), "data_offsets": [offset, offset + len(data)]}
        offset += len(data)
        blobs.append(data)
    text = json.dumps(header, separators=(",", ":")).encode("utf-8")
    text += b" " * ((8 - len(text) % 8) % 8)
    staged = path + ".partial"
    with open(staged, "wb") as f:
        f.write(struct.pack("<Q", len(text)))
        f.write(text)
        for blob in blobs:
            f.write(blob)
        f.flush()
        os.fsync(f.fileno())
    os.replace(staged, path)


class CalibrationRecorder:
    """Forward pre-hooks on the adapted linear layers; each flush() writes one file.

    `modules`: base module names (PEFT's "base_model.model." prefix is stripped when matching).
    `keep`: optional callable(module_name, inputs_2d) -> boolean row mask, e.g. to drop padded
    vision-language tokens.
    """

    def __init__(self, model, modules, expert, out_dir, dtype=np.float16, keep=None):
        self.expert, self.out_dir, self.dtype, self.keep = expert, out_dir, dtype, keep
        self.buffers = {}
        self.part = 0
        self.handles = []
        wanted = set(modules)
        os.makedirs(out_dir, exist_ok=True)
        for name, layer in model.named_modules():
            base = name[len("base_model.model."):] if name.startswith("base_model.model.") else name
            if base in wanted:
                self.handles.append(layer.register_forward_pre_hook(self._hook(base)))
                wanted.discard(base)
        if wanted:
            raise ValueError("modules not found in the model: " + ", ".join(sorted(wanted)))

    def _hook(self, module):
        def record(layer, inputs):
            x = inputs[0].detach()
            x = x.reshape(-1, x.shape[-1]).float().cpu().numpy()
            if self.keep is not None:
                x = x[self.keep(module, x)]
            if len(x):
                self.buffers.setdefault(module, []).append(x.astype(self.dtype))
        return record

    def flush(self):
        if not self.buffers:
            return None
        tensors = {f"calib.{m}.{self.expert}": np.concatenate(rows) for m, rows in self.buffers.items()}
        path = os.path.join(self.out_dir, f"{self.expert}-{self.part:04d}.safetensors")
        write_safetensors(path, tensors, {"format": "pt", "pwmerge.kind": "ssr-raw"})
        self.buffers.clear()
        self.part += 1
        return path

    def close(self):
        self.flush()
        for h in self.handles:
            h.remove()


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--demo", nargs="+", metavar="MODULE:WIDTH", required=True, help="modules and their input widths")
    parser.add_argument("--experts", nargs="+", required=True, help="expert folder names")
    parser.add_argument("--tokens", type=int, default=490, help="tokens per expert and module")
    parser.add_argument("--out", required=True, help="file to write")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    tensors = {}
    for spec in args.demo:
        module, width = spec.rsplit(":", 1)
        for expert in args.experts:
            tensors[f"calib.{module}.{expert}"] = rng.standard_normal((args.tokens, int(width)), dtype=np.float32)
    write_safetensors(args.out, tensors, {"format": "pt", "pwmerge.kind": "ssr-raw"})


if __name__ == "__main__":
    main()
