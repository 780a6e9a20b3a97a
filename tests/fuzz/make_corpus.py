#!/usr/bin/env python3
"""Writes the seed corpora of the fuzz targets (tests/fuzz/corpus/<target>/).

Seeds are small valid inputs plus one input per rule the readers enforce, so the fuzzer starts
next to every error path. Run it again after changing a seed; files it does not write (crash
reproducers added by hand, named crash-*) are left alone.

    python3 tests/fuzz/make_corpus.py [--fixtures /work/shared/fixtures/real-adapters]
"""
import argparse
import json
import os
import struct

HERE = os.path.dirname(os.path.abspath(__file__))

# dtype name -> bits, in the safetensors crate's enum (alignment) order.
DTYPES = [("BOOL", 8), ("F4", 4), ("F6_E2M3", 6), ("F6_E3M2", 6), ("U8", 8), ("I8", 8),
          ("F8_E5M2", 8), ("F8_E4M3", 8), ("F8_E8M0", 8), ("F8_E4M3FNUZ", 8), ("F8_E5M2FNUZ", 8),
          ("I16", 16), ("U16", 16), ("F16", 16), ("BF16", 16), ("I32", 32), ("U32", 32),
          ("F32", 32), ("C64", 64), ("F64", 64), ("I64", 64), ("U64", 64)]


def image(header: bytes, data: bytes = b"") -> bytes:
    return struct.pack("<Q", len(header)) + header + data


def compact(obj) -> bytes:
    return json.dumps(obj, separators=(",", ":"), ensure_ascii=False).encode()


def padded(header: bytes) -> bytes:
    return header + b" " * ((8 - len(header) % 8) % 8)


def file_of(tensors, metadata={"format": "pt"}) -> bytes:
    """tensors: list of (name, dtype, shape, data) in file order."""
    header, offset, data = {}, 0, b""
    if metadata is not None:
        header["__metadata__"] = metadata
    for name, dtype, shape, payload in tensors:
        header[name] = {"dtype": dtype, "shape": shape, "data_offsets": [offset, offset + len(payload)]}
        offset += len(payload)
        data += payload
    return image(padded(compact(header)), data)


def entry(dtype, shape, offsets):
    return {"dtype": dtype, "shape": shape, "data_offsets": offsets}


def safetensors_seeds():
    f32 = lambda *v: struct.pack("<%df" % len(v), *v)
    every = []
    order = sorted(range(len(DTYPES)), key=lambda i: -i)
    for i in order:
        name, bits = DTYPES[i]
        every.append(("t_" + name, name, [2, 4], bytes((j * 37 + i) & 0xFF for j in range(bits))))
    seeds = {
        "valid_single_f32": file_of([("x", "F32", [2], f32(1.0, 2.0))]),
        "valid_every_dtype": file_of(every),
        "valid_empty_and_scalar": file_of([("s", "F64", [], struct.pack("<d", 0.5)), ("e", "F32", [0], b""),
                                           ("e2", "BF16", [3, 0], b""), ("b", "BOOL", [1], b"\x01")]),
        "valid_lora_pair": file_of([
            ("base_model.model.blocks.0.attn.q.lora_A.weight", "F32", [2, 3], f32(*range(6))),
            ("base_model.model.blocks.0.attn.q.lora_B.weight", "F32", [3, 2], f32(*range(6))),
        ], metadata={"format": "pt", "note": "é"}),
        "valid_sub_byte": file_of([("f4", "F4", [3, 2], b"\x12\x34\x56"), ("f6", "F6_E2M3", [4], b"abc")]),
        "valid_no_tensors": file_of([]),
        "valid_no_metadata": file_of([("h", "F16", [2], b"\x00\x3c\x00\xc0")], metadata=None),
        "valid_whitespace_padding": image(b" \n" + compact({"x": entry("U8", [2], [0, 2])}) + b"\t\n\r ", b"ok"),
        "valid_unknown_fields_unordered": image(compact({
            "late": {"dtype": "U8", "shape": [2], "data_offsets": [3, 5], "extra": [1, {"a": None}]},
            "early": entry("U8", [3], [0, 3]),
        }), b"abcde"),
        # One seed per rule of the reader.
        "bad_empty": b"",
        "bad_seven_bytes": b"\x08\x00\x00\x00\x00\x00\x00",
        "bad_header_too_large": struct.pack("<Q", 100_000_001) + b"{}",
        "bad_header_past_eof": struct.pack("<Q", 64) + b"{}",
        "bad_not_utf8": image(b'{"a\xff":{}}'),
        "bad_json": image(b'{"t":{"dtype":"F32",'),
        "bad_nul_then_garbage": image(b"{}\x00" + compact({"x": entry("U8", [1], [0, 1])}), b"x"),
        "bad_array_header": image(b'[{"dtype":"F32","shape":[],"data_offsets":[0,4]}]', bytes(4)),
        "bad_unknown_dtype": image(compact({"t": entry("f32", [1], [0, 4])}), bytes(4)),
        "bad_float_shape": image(b'{"t":{"dtype":"F32","shape":[2.0],"data_offsets":[0,8]}}', bytes(8)),
        "bad_negative_offsets": image(compact({"t": entry("F32", [1], [-4, 0])}), bytes(4)),
        "bad_overlap": image(compact({"a": entry("F32", [2], [0, 8]), "b": entry("F32", [2], [4, 12])}), bytes(12)),
        "bad_gap_and_trailing": image(compact({"a": entry("F32", [1], [0, 4]), "b": entry("F32", [1], [8, 12])}), bytes(13)),
        "bad_span_mismatch": image(compact({"t": entry("F32", [3], [0, 8])}), bytes(8)),
        "bad_duplicate_name": image(b'{"t":{"dtype":"U8","shape":[1],"data_offsets":[0,1]},'
                                    b'"t":{"dtype":"U8","shape":[1],"data_offsets":[1,2]}}', b"ab"),
        "bad_metadata_number": image(b'{"__metadata__":{"format":"pt","step":1}}'),
        "bad_numel_overflow": image(compact({"h": entry("U8", [4294967296, 4294967297], [0, 0])})),
        "bad_rank_9": image(compact({"t": entry("F32", [1] * 9, [0, 4])}), bytes(4)),
        "bad_f4_odd": image(compact({"q": entry("F4", [3], [0, 2])}), bytes(2)),
        "bad_offset_above_2pow53": image(b'{"t":{"dtype":"U8","shape":[1],"data_offsets":[0,9007199254740993]}}', b"x"),
        "bad_deep_nesting": image(b'{"t":{"x":' + b"[" * 70 + b"]" * 70 + b"}}"),
    }
    return seeds


def adapter_config_seeds(fixtures):
    seeds = {}
    real = ["ironhack-pr127-tiny-gpt2", "guilhermmeabreu-opt-125m-bf16", "apurvandroid-t5-small-summarizer",
            "trungmac07-bert-base-cased-r1", "kuntya-distilbert-classifier-lora", "brnn043-bert-base-uncased-emotion",
            "bk7195-open-calm-1b-fp16", "shahid-mo-distilgpt2-sft", "0112ly-gemma3-270m-logo"]
    if fixtures:
        for name in real:
            path = os.path.join(fixtures, name, "adapter_config.json")
            if os.path.exists(path):
                with open(path, "rb") as f:
                    seeds["real_" + name] = f.read()
    base = {"peft_type": "LORA", "r": 8, "lora_alpha": 16, "target_modules": ["q_proj", "v_proj"]}
    def cfg(**kw):
        c = dict(base)
        c.update(kw)
        return json.dumps(c, indent=2).encode()
    seeds.update({
        "valid_empty_object": b"{}",
        "valid_patterns": cfg(rank_pattern={"blocks\\.0\\.attn\\.q": 4, "v_proj": 2},
                              alpha_pattern={"q_proj": 8.5}, use_rslora=True),
        "valid_regex_targets": cfg(target_modules=".*\\.(to_q|to_k)$", exclude_modules=["blocks.1.to_q"]),
        "valid_all_linear_layers": cfg(target_modules="all-linear", layers_to_transform=[0, 2],
                                       layers_pattern=["layers", "blocks"], modules_to_save=["classifier"]),
        "valid_dora_bias": cfg(use_dora=True, lora_bias=True, bias="all", init_lora_weights="gaussian",
                               layers_to_transform=3, layers_pattern="h"),
        "bad_r_zero": cfg(r=0),
        "bad_r_float": cfg(r=8.0),
        "bad_alpha_string": cfg(lora_alpha="16"),
        "bad_bias": cfg(bias="some"),
        "bad_regex": cfg(target_modules="(unclosed"),
        "bad_rank_pattern_regex": cfg(rank_pattern={"a[": 4}),
        "bad_peft_type": cfg(peft_type="IA3"),
        "bad_duplicate_key": b'{"r": 8, "lora_alpha": 16, "r": 4}',
        "bad_not_object": b'["r", 8]',
        "bad_invalid_utf8": b'{"target_modules": ["q\xc0\xafproj"]}',
        "bad_deep_nesting": b'{"rank_pattern":' + b"[" * 70 + b"]" * 70 + b"}",
        # Found by fuzzing: std::regex compiled recursively and overflowed the stack on these.
        # RE2 (linear time, no recursion) takes the nested groups; the 40 KB pattern is over
        # the size limit.
        "valid_regex_nested_groups": json.dumps({"target_modules": "(" * 6000 + "a" + ")" * 6000}).encode(),
        "bad_crash_regex_many_quantifiers": json.dumps({"rank_pattern": {"a*" * 20000: 4}}).encode(),
        # Backtracked for more than 10 minutes under std::regex; linear under RE2.
        "valid_regex_catastrophic_backtracking": cfg(target_modules="([a-z_0-9.]+)+Q", rank_pattern={"([a-z_0-9.]+)+Q": 4}),
        # What RE2 cannot express is refused, not run slowly.
        "bad_regex_backreference": cfg(target_modules="(q)\\1_proj"),
        "bad_regex_lookahead": cfg(rank_pattern={"(?=q)q_proj": 4}),
    })
    return seeds


def write_all(folder, seeds):
    os.makedirs(folder, exist_ok=True)
    for name, data in sorted(seeds.items()):
        with open(os.path.join(folder, name), "wb") as f:
            f.write(data)
    print(f"{folder}: {len(seeds)} seeds")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--fixtures", default=os.path.join(HERE, "..", "..", "..", "shared", "fixtures", "real-adapters"),
                        help="folder of real PEFT adapters whose adapter_config.json files become seeds")
    args = parser.parse_args()
    fixtures = args.fixtures if os.path.isdir(args.fixtures) else None
    write_all(os.path.join(HERE, "corpus", "safetensors"), safetensors_seeds())
    write_all(os.path.join(HERE, "corpus", "adapter_config"), adapter_config_seeds(fixtures))


if __name__ == "__main__":
    main()
