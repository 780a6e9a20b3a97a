#!/usr/bin/python3
"""pwmerge from Python: merge a bank, check the result, and route episodes in-process as a robot
runtime's control loop would.

    build/cli/pwmerge synth --profile gr00t-n1.5-tiny --experts 6 --contexts 20 --out rbank
    PYTHONPATH=build/python examples/python_route.py rbank

(After `cmake --install build`, `import pwmerge` needs no PYTHONPATH.)
"""
import json
import struct
import sys

import numpy as np

import pwmerge


def read_contexts(path):
    """The batched context file synth writes: context [E, P, d] float32, mask [E, P], labels [E]."""
    with open(path, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        header, data = json.loads(f.read(n)), f.read()
    dtypes = {"F32": np.float32, "U8": np.uint8, "BOOL": np.bool_, "I64": np.int64}
    return {name: np.frombuffer(data[slice(*info["data_offsets"])], dtypes[info["dtype"]]).reshape(info["shape"])
            for name, info in header.items() if name != "__metadata__"}


def main(bank_dir):
    # A static merge, as the CI step runs it; the report is what `pwmerge static --json` prints.
    report = pwmerge.static("ties", f"{bank_dir}/experts", f"{bank_dir}-ties", base=f"{bank_dir}/base",
                            density=0.2, lambda_=0.8, force=True)
    print("merged", report["outputs"]["merged_tensors"], "tensors into", report["outputs"]["out_dir"])
    problems = pwmerge.verify(f"{bank_dir}/base", f"{bank_dir}-ties")
    print("verify:", problems or "clean")

    # Routing in the runtime: open the bank once, then one decision per episode's first context.
    bank = pwmerge.Bank(f"{bank_dir}/experts")
    router = pwmerge.Router(bank, select="adaptive")
    episodes = read_contexts(f"{bank_dir}/contexts.safetensors")
    for e in range(len(episodes["context"])):
        decision = router.route(episodes["context"][e], mask=episodes["mask"][e].astype(bool))
        label = bank.experts[episodes["labels"][e]]
        weights = ", ".join(f"{name} {w:.3f}" for name, w in zip(decision.selected, decision.weights))
        print(f"episode {e:2d}: k={decision.k} {weights}  [label {label}]")
        if e == 0:
            # The merged factors of one module for this decision's experts, as a runtime loads
            # them into its own LoRA layer: dW = sum_t gamma_t s_t B_t A_t.
            module = router.layers[0]
            b, a = bank.update(module, "ta", weights=decision.coefficients)
            print(f"  {module}: B {b.shape}, A {a.shape}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "rbank")
