"""pwmerge.methods, inspect, static, verify and run against the `pwmerge` command on the tiny
bank: equal reports (timings aside) and byte-identical outputs."""
import json

import pytest

import pwmerge
from conftest import cli_json, run_cli, tree_bytes


def without_timings(report, out_from, out_to):
    """The report with what differs between two runs removed: timings, peak RSS, the output path."""
    text = json.dumps(report).replace(str(out_from), str(out_to))
    report = json.loads(text)
    report.pop("timings", None)
    report.pop("peak_rss_bytes", None)
    return report


def test_methods_are_the_registry_the_cli_lists():
    assert pwmerge.methods() == cli_json("methods")["methods"]
    names = [m["name"] for m in pwmerge.methods()]
    assert {"wa", "ta", "ties", "tsv", "iso-cts"} <= set(names)


@pytest.mark.parametrize("what", ["experts", "experts/expert-01", "base"])
def test_inspect_reports_what_the_cli_reports(bank, what):
    path = bank / what
    assert pwmerge.inspect(str(path)) == cli_json("inspect", path)
    assert pwmerge.inspect(str(path), tensors=True) == cli_json("inspect", path, "--tensors")


@pytest.mark.parametrize("method,params,flags", [
    ("ties", {"density": 0.3, "lambda_": 0.8}, ["--density", "0.3", "--lambda", "0.8"]),
    ("tsv", {"space": "weight", "dtype": "f32"}, ["--space", "weight", "--dtype", "f32"]),
    ("wa", {"lambda": [0.5, 1.0]}, ["--lambda", "0.5,1"]),
])
def test_static_writes_the_bytes_the_cli_writes(bank, tmp_path, method, params, flags):
    ours, theirs = tmp_path / "python", tmp_path / "cli"
    report = pwmerge.static(method, str(bank / "experts"), str(ours), base=str(bank / "base"), threads=2, **params)
    expected = cli_json("static", "--method", method, "--experts-dir", bank / "experts", "--base", bank / "base",
                        "--out", theirs, "--threads", 2, *flags)
    assert without_timings(report, ours, theirs) == without_timings(expected, theirs, theirs)
    assert tree_bytes(ours) == tree_bytes(theirs)


def test_static_adapter_from_a_list_and_a_dict_of_experts(bank, tmp_path):
    folders = [str(bank / "experts" / f"expert-0{i}") for i in range(3)]
    pwmerge.static("ta", folders, str(tmp_path / "list"), format="adapter")
    pwmerge.static("ta", {f"e{i}": f for i, f in enumerate(folders)}, str(tmp_path / "named"), format="adapter")
    run_cli("static", "--method", "ta", "--format", "adapter", "--out", tmp_path / "cli", *sum([["--expert", f] for f in folders], []))
    assert tree_bytes(tmp_path / "list") == tree_bytes(tmp_path / "cli")
    named = pwmerge.inspect(str(tmp_path / "named"))
    assert named["kind"] == "adapter"
    manifest = json.loads((tmp_path / "named" / "pwmerge.json").read_text())
    assert manifest["merge"]["experts"] == ["e0", "e1", "e2"]


def test_verify_lists_the_problems_the_cli_finds(bank, tmp_path):
    out = tmp_path / "merged"
    pwmerge.static("wa", str(bank / "experts"), str(out), base=str(bank / "base"))
    assert pwmerge.verify(str(bank / "base"), str(out)) == []
    shard = sorted(out.glob("*.safetensors"))[0]
    data = bytearray(shard.read_bytes())
    data[-1] ^= 0x01
    shard.write_bytes(bytes(data))
    problems = pwmerge.verify(str(bank / "base"), str(out))
    assert problems and any(shard.name in p for p in problems)
    code, stdout, _ = run_cli("verify", "--base", bank / "base", out, "--json", check=False)
    assert code == 3
    assert problems == json.loads(stdout)["problems"]


def test_run_reports_and_writes_what_the_cli_does(bank, tmp_path):
    for name in ("python", "cli"):
        (tmp_path / f"{name}.yaml").write_text(
            f"base: {bank / 'base'}\nexperts_dir: {bank / 'experts'}\n"
            f"output: {{dir: {tmp_path / name}, format: adapter}}\n"
            "merges:\n  - {method: ties, density: [0.2, 0.5]}\n  - {method: wa}\n")
    plan = pwmerge.run(str(tmp_path / "python.yaml"), plan=True)
    assert [u["name"] for u in plan["units"]] == [u["name"] for u in cli_json("run", tmp_path / "cli.yaml", "--plan")["units"]]
    assert len(plan["units"]) == 3 and not (tmp_path / "python").exists()
    report = pwmerge.run(str(tmp_path / "python.yaml"))
    expected = cli_json("run", tmp_path / "cli.yaml")
    strip = lambda r: [{k: v for k, v in u.items() if k != "timings"} for u in r["units"]]
    assert strip(report) == strip(expected)
    ours, theirs = tree_bytes(tmp_path / "python"), tree_bytes(tmp_path / "cli")
    assert ours.keys() == theirs.keys()
    for name in ours:  # merged files are identical; the recipe's own path differs in reports and manifests
        if name.endswith(".safetensors"):
            assert ours[name] == theirs[name], name


def test_run_takes_a_dict_with_the_recipes_keys(bank, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "recipe.yaml").write_text(
        f"base: {bank / 'base'}\nexperts_dir: {bank / 'experts'}\noutput: {{dir: from-file, format: adapter}}\n"
        "merges:\n  - {method: ties, density: 0.3}\n")
    recipe = {"base": str(bank / "base"), "experts_dir": str(bank / "experts"),
              "output": {"dir": "from-dict", "format": "adapter"},  # relative to the working folder
              "merges": [{"method": "ties", "density": 0.3}]}
    report = pwmerge.run(recipe)
    assert [u["name"] for u in report["units"]] == ["ties-density-0.3"]
    pwmerge.run(tmp_path / "recipe.yaml")  # a path-like works too
    ours, theirs = tree_bytes(tmp_path / "from-dict"), tree_bytes(tmp_path / "from-file")
    assert [n for n in ours if n.endswith(".safetensors")] == [n for n in theirs if n.endswith(".safetensors")]
    for name in ours:
        if name.endswith(".safetensors"):
            assert ours[name] == theirs[name], name
    with pytest.raises(pwmerge.ConfigError, match="recipe \\(a document\\)"):
        pwmerge.run({"merges": [{"method": "ties", "densty": 0.3}], "experts_dir": str(bank / "experts")})
