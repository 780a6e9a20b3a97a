// pwmerge.inspect, methods, verify, static and run: the CLI's commands (cli/commands.h), their
// reports as Python objects.
#include "bindings.h"

#include "calls.h"
#include "commands.h"
#include "convert.h"
#include "errors.h"
#include "kwargs.h"

#include <pybind11/stl.h>

namespace pwmerge::python {
namespace py = pybind11;
using namespace pybind11::literals;

void bind_commands(py::module_& m) {
  m.def(
      "methods", [] { return to_python(cli::methods_command()["methods"]); },
      "Every merge method with its parameters, defaults, ranges and references (pwmerge methods --json).");

  m.def(
      "inspect",
      [](const std::string& path, const std::string& interface, bool tensors) {
        return to_python(long_call([&] { return cli::inspect_command(path, interface, tensors); }));
      },
      "path"_a, "interface"_a = "auto", "tensors"_a = false,
      "What a checkpoint, an adapter or run folder, a folder of experts or a .safetensors file holds "
      "(pwmerge inspect --json); tensors=True lists every tensor.");

  m.def(
      "verify",
      [](const std::string& base, const std::string& merged, const std::string& interface, bool recompute, const py::object& experts,
         const std::string& calib) {
        cli::VerifyArgs args;
        args.base = base;
        args.merged = merged;
        args.interface = interface;
        args.recompute = recompute;
        if (!experts.is_none()) set_experts(args.bank, experts);
        args.calib = calib;
        const Json report = long_call([&] { return cli::verify_command(args); });
        return to_python(report["problems"]);
      },
      "base"_a, "merged"_a, "interface"_a = "auto", "recompute"_a = false, "experts"_a = py::none(), "calib"_a = "",
      "Re-check a merged output against its manifest and its base (pwmerge verify): the problems found, an empty list when "
      "it is clean. recompute=True (with the experts) also re-runs the recorded merge and compares every byte.");

  m.def(
      "static",
      [](const std::string& method, const py::object& experts, const std::string& out, const std::optional<std::string>& base,
         const std::string& format, const py::kwargs& params) {
        cli::StaticArgs args;
        args.method = method;
        set_experts(args.bank, experts);
        args.output.out = out;
        if (base) args.bank.base = *base;
        args.output.format = format;
        set_static_options(args, params, true);
        return to_python(long_call([&] { return cli::static_command(args); }));
      },
      "method"_a, "experts"_a, "out"_a, "base"_a = py::none(), "format"_a = "checkpoint",
      "Merge every expert with a static method into a checkpoint or an adapter at `out` (pwmerge static); returns the report "
      "`--json` prints. Keywords: lambda (or lambda_), space, weights, seed, calib, the method's parameters (pwmerge.methods()), "
      "dtype, threads, out_rank, force, hash_cache, interface, allow_interface_changes.");

  m.def(
      "run",
      [](const py::object& recipe, bool plan, const std::string& shard, bool force, std::optional<unsigned> threads,
         const std::string& hash_cache) {
        cli::RunArgs args;
        if (py::isinstance<py::dict>(recipe)) args.document = to_json(recipe, "recipe");
        else if (py::isinstance<py::str>(recipe) || py::hasattr(recipe, "__fspath__")) args.recipe = py::module_::import("os").attr("fspath")(recipe).cast<std::string>();
        else throw_usage("recipe: expected a path or a dict with the recipe's keys");
        args.plan = plan;
        args.shard = shard;
        args.force = force;
        args.threads = threads;
        args.hash_cache = hash_cache;
        return to_python(long_call([&] { return cli::run_command(args); }));
      },
      "recipe"_a, "plan"_a = false, "shard"_a = "0/1", "force"_a = false, "threads"_a = py::none(), "hash_cache"_a = "",
      "Every merge of a YAML recipe, or one shard of them (pwmerge run); or, given an output's pwmerge.json, its recorded "
      "point merged again and compared. `recipe` is a path, or a dict with the recipe's keys (paths in it relative to the "
      "working folder). Returns the report `--json` prints.");
}

}  // namespace pwmerge::python
