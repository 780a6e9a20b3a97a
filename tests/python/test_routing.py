"""pwmerge.Bank and pwmerge.Router: decisions equal to `pwmerge route` on the same tokens, bit for
bit, from every kind of context array; merged factors equal to independent sums and to the CLI's
adapter."""
import json

import numpy as np
import pytest

import pwmerge
from conftest import cli_json, read_safetensors, run_cli, to_bf16_bits, write_safetensors


@pytest.fixture(scope="module")
def contexts(bank):
    return read_safetensors(bank / "contexts.safetensors")


@pytest.fixture(scope="module")
def experts(bank):
    return pwmerge.Bank(str(bank / "experts"))


def cli_decisions(bank, context_file, *flags):
    report = cli_json("route", "--experts-dir", bank / "experts", "--context", context_file, *flags)
    return [{k: v for k, v in d.items() if k not in ("episode", "label")} for d in report["decisions"]]


@pytest.mark.parametrize("select", ["adaptive", "top1", "top2", "top=3"])
def test_decisions_equal_the_cli_for_every_select_mode(bank, contexts, experts, select):
    router = pwmerge.Router(experts, select=select)
    expected = cli_decisions(bank, bank / "contexts.safetensors", "--select", select)
    for e, want in enumerate(expected):
        context = contexts["context"][e]
        assert context.dtype == np.float32 and context.flags.c_contiguous
        decision = router.route(context, mask=contexts["mask"][e].astype(bool))
        assert decision.to_dict() == want  # JSON numbers compare as doubles: bit for bit
        assert decision.k == want["k"] and decision.selected == want["selected"]
        assert decision.weights == want["weights"] and decision.scores == want["scores"]
        gamma = dict(zip(decision.selected, decision.weights))
        assert decision.coefficients == [gamma.get(name, 0.0) for name in experts.experts]


def test_per_layer_dict_strided_and_float64_contexts_give_the_same_decision(contexts, experts):
    router = pwmerge.Router(experts)
    context, mask = contexts["context"][3], contexts["mask"][3].astype(bool)
    shared = router.route(context, mask=mask).to_dict()
    assert router.route({layer: context for layer in router.layers}, mask=mask).to_dict() == shared
    padded = np.zeros((context.shape[0], context.shape[1] * 2), np.float32)
    padded[:, ::2] = context
    assert router.route(padded[:, ::2], mask=mask).to_dict() == shared  # a strided view, converted
    # float64 holding float32 values converts exactly.
    assert router.route(context.astype(np.float64), mask=mask).to_dict() == shared


def test_bfloat16_bits_route_as_a_bf16_context_file_does(bank, contexts, experts, tmp_path):
    bits = to_bf16_bits(contexts["context"])
    path = tmp_path / "bf16.safetensors"
    write_safetensors(path, {"context": ("BF16", bits), "mask": ("U8", contexts["mask"].astype(np.uint8))})
    expected = cli_decisions(bank, path)
    router = pwmerge.Router(experts)
    for e, want in enumerate(expected):
        assert router.route(bits[e], mask=contexts["mask"][e]).to_dict() == want


def test_float16_contexts_route_as_an_f16_context_file_does(bank, contexts, experts, tmp_path):
    half = contexts["context"][:4].astype(np.float16)
    path = tmp_path / "f16.safetensors"
    write_safetensors(path, {"context": ("F16", half), "mask": ("U8", contexts["mask"][:4].astype(np.uint8))})
    expected = cli_decisions(bank, path)
    router = pwmerge.Router(experts)
    for e, want in enumerate(expected):
        assert router.route(half[e], mask=contexts["mask"][e]).to_dict() == want


def test_router_refuses_bad_contexts_and_options(contexts, experts):
    router = pwmerge.Router(experts)
    with pytest.raises(pwmerge.ShapeError):
        router.route(contexts["context"][0][:, :10])
    with pytest.raises(pwmerge.UsageError):
        router.route(contexts["context"][0].reshape(-1))
    with pytest.raises(pwmerge.UsageError):
        router.route(contexts["context"][0].astype(np.int32))
    with pytest.raises(pwmerge.UsageError):
        pwmerge.Router(experts, select="top=9")
    with pytest.raises(pwmerge.UsageError):
        pwmerge.Router(experts, score="cosine")


def expert_update(bank, expert, module):
    """s B A of one expert's module, from its files (scale lora_alpha / r)."""
    folder = bank / "experts" / expert
    config = json.loads((folder / "adapter_config.json").read_text())
    tensors = read_safetensors(folder / "adapter_model.safetensors")
    key = f"base_model.model.{module}"
    b, a = tensors[f"{key}.lora_B.weight"], tensors[f"{key}.lora_A.weight"]
    return config["lora_alpha"] / config["r"] * b.astype(np.float64) @ a.astype(np.float64)


def test_bank_update_is_the_merge_of_the_experts_files(bank, experts):
    module = experts.modules[5]
    b, a = experts.update(module, "ta", lambda_=0.5)
    expected = 0.5 * sum(expert_update(bank, e, module) for e in experts.experts)
    assert b.dtype == np.float64 and b.shape[1] == a.shape[0]
    np.testing.assert_allclose(b @ a, expected, rtol=0, atol=1e-12 * np.abs(expected).max())
    wa_b, wa_a = experts.update(module, "wa")
    np.testing.assert_allclose(wa_b @ wa_a, expected * 2 / len(experts), rtol=0, atol=1e-12 * np.abs(expected).max())


def test_bank_update_equals_the_cli_adapter(bank, experts, tmp_path):
    run_cli("static", "--method", "ties", "--density", "0.4", "--format", "adapter", "--dtype", "f32",
            "--experts-dir", bank / "experts", "--out", tmp_path / "cli")
    written = read_safetensors(tmp_path / "cli" / "adapter_model.safetensors")
    config = json.loads((tmp_path / "cli" / "adapter_config.json").read_text())
    assert not config["rank_pattern"] and not config["alpha_pattern"]  # one rank and one scale for every module
    scale = config["lora_alpha"] / config["r"]
    for module in experts.modules[:6]:
        b, a = experts.update(module, "ties", density=0.4)
        key = f"base_model.model.{module}"
        assert written[f"{key}.lora_A.weight"].shape[0] == config["r"]
        cli = scale * written[f"{key}.lora_B.weight"].astype(np.float64) @ written[f"{key}.lora_A.weight"].astype(np.float64)
        np.testing.assert_allclose(b @ a, cli, rtol=0, atol=1e-6 * np.abs(cli).max())


def test_bank_refuses_unknown_modules_and_keywords(experts):
    with pytest.raises(pwmerge.UsageError, match="no expert adapts module"):
        experts.update("no.such.module")
    with pytest.raises(pwmerge.UsageError, match="unknown keyword argument 'densty'"):
        experts.update(experts.modules[0], "ties", densty=0.2)
    with pytest.raises(pwmerge.UsageError):
        experts.update(experts.modules[0], "ties", density=2.0)


def test_float32_contexts_are_read_in_place_and_others_converted(contexts):
    from pwmerge import _pwmerge
    context = contexts["context"][0]
    assert _pwmerge._reads_in_place(context)
    assert _pwmerge._reads_in_place(np.ascontiguousarray(context))
    assert not _pwmerge._reads_in_place(np.asfortranarray(context))  # column-major: converted
    assert not _pwmerge._reads_in_place(context.astype(np.float64))
    assert not _pwmerge._reads_in_place(to_bf16_bits(context))
