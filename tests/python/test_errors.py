"""pwmerge's errors as Python exceptions: the class of the category, the C++ error's fields, and
the message the command line prints."""
import pytest

import pwmerge
from conftest import run_cli


def cli_error(*args):
    code, _, err = run_cli(*args, check=False)
    assert code != 0
    return err.strip().removeprefix("pwmerge: error: ").removeprefix("pwmerge: usage error: ").removesuffix(" (see --help)")


def test_a_corrupt_header_is_a_format_error_with_path_and_offset(tmp_path):
    path = tmp_path / "bad.safetensors"
    path.write_bytes((64).to_bytes(8, "little") + b'{"x": {"dtype": "F32", "shape": [2], "data_offsets": [0, 9]}}   ')
    with pytest.raises(pwmerge.FormatError) as caught:
        pwmerge.inspect(str(path))
    error = caught.value
    assert isinstance(error, pwmerge.Error) and error.category == "format"
    assert error.path == str(path) and error.tensor == "x"
    assert error.offset is None  # the C++ error names no byte offset here (kNoOffset)
    assert error.detail == "data_offsets span 9 bytes but F32 [2] needs 8"
    assert str(error) == cli_error("inspect", path)


def test_a_missing_folder_names_it(tmp_path):
    with pytest.raises(pwmerge.Error) as caught:
        pwmerge.static("wa", str(tmp_path / "nowhere"), str(tmp_path / "out"), format="adapter")
    assert str(tmp_path / "nowhere") in str(caught.value)
    assert str(caught.value) == cli_error("static", "--method", "wa", "--experts-dir", tmp_path / "nowhere", "--out", tmp_path / "out",
                                          "--format", "adapter")
    assert not (tmp_path / "out").exists()


def test_usage_errors_are_value_errors_and_name_the_option(bank, tmp_path):
    with pytest.raises(pwmerge.UsageError, match="unknown keyword argument 'densty'"):
        pwmerge.static("ties", str(bank / "experts"), str(tmp_path / "a"), densty=0.2)
    with pytest.raises(ValueError, match="--density"):
        pwmerge.static("ties", str(bank / "experts"), str(tmp_path / "a"), format="adapter", density=1.5)
    with pytest.raises(pwmerge.UsageError, match="--method"):
        pwmerge.static("route", str(bank / "experts"), str(tmp_path / "a"))
    with pytest.raises(pwmerge.UsageError, match="--format"):
        pwmerge.static("wa", str(bank / "experts"), str(tmp_path / "a"), format="onnx")
    with pytest.raises(pwmerge.UsageError, match="--dtype"):
        pwmerge.static("wa", str(bank / "experts"), str(tmp_path / "a"), base=str(bank / "base"), dtype="f8")
    assert not (tmp_path / "a").exists()


def test_experts_with_their_own_action_interface_are_an_interface_error(tmp_path):
    # The paper's ablation bank: each expert trained its own action encoder and decoder.
    bank = tmp_path / "bank"
    run_cli("synth", "--profile", "gr00t-n1.5-tiny", "--experts", 2, "--interface", "task-specific", "--out", bank)
    with pytest.raises(pwmerge.InterfaceError) as caught:
        pwmerge.static("wa", str(bank / "experts"), str(tmp_path / "out"), base=str(bank / "base"))
    assert caught.value.category == "interface"
    assert str(caught.value) == cli_error("static", "--method", "wa", "--experts-dir", bank / "experts", "--base", bank / "base",
                                          "--out", tmp_path / "out")
    assert not (tmp_path / "out").exists()
