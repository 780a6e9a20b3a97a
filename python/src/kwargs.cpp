#include "kwargs.h"

#include "convert.h"
#include "errors.h"

#include <pwmerge/methods.h>

namespace pwmerge::python {
namespace py = pybind11;
namespace {

// A number list as the CLI takes it: "a,b,c" (each value in its shortest exact decimal form).
std::string number_list(const py::handle& value, const std::string& name) {
  if (py::isinstance<py::str>(value)) return value.cast<std::string>();
  const Json list = to_json(value, name);
  if (list.is_number()) return list.dump();
  if (!list.is_array()) throw_usage(name + ": expected a number, a list of numbers or a string such as \"0.1:1.0:0.1\"");
  std::string text;
  for (const auto& v : list) {
    if (!v.is_number()) throw_usage(name + ": expected numbers, got " + v.dump());
    text += (text.empty() ? "" : ",") + v.dump();
  }
  return text;
}

template <typename T>
T cast(const py::handle& value, const std::string& name, const char* expected) {
  try {
    return value.cast<T>();
  } catch (const py::cast_error&) {
    throw_usage(name + ": expected " + expected + ", got " + py::str(py::type::of(value)).cast<std::string>());
  }
}

}  // namespace

void set_experts(cli::BankArgs& bank, const py::handle& experts) {
  if (py::isinstance<py::str>(experts)) {
    bank.experts_dir = experts.cast<std::string>();
  } else if (py::isinstance<py::dict>(experts)) {
    for (const auto& [name, folder] : experts.cast<py::dict>())
      bank.experts.push_back(cast<std::string>(name, "experts", "{name: folder} of strings") + "=" +
                             cast<std::string>(folder, "experts", "{name: folder} of strings"));
  } else {
    for (const auto& folder : cast<py::list>(experts, "experts", "a folder, a list of folders or {name: folder}"))
      bank.experts.push_back(cast<std::string>(folder, "experts", "folders as strings"));
  }
}

void set_static_options(cli::StaticArgs& args, const py::kwargs& params, bool output) {
  for (const auto& [key, value] : params) {
    const std::string name = key.cast<std::string>();
    if (name == "lambda" || name == "lambda_") args.lambda = number_list(value, "lambda");
    else if (name == "weights") args.weights = number_list(value, "weights");
    else if (name == "space") args.space = cast<std::string>(value, name, "a string");
    else if (name == "seed") args.seed = cast<std::uint64_t>(value, name, "a non-negative integer");
    else if (name == "calib") args.calib = cast<std::string>(value, name, "a path");
    else if (output && name == "dtype") args.output.dtype = cast<std::string>(value, name, "base, f32, bf16 or f16");
    else if (output && name == "threads") args.output.threads = cast<unsigned>(value, name, "a non-negative integer");
    else if (output && name == "out_rank") args.output.out_rank = cast<std::int64_t>(value, name, "an integer");
    else if (output && name == "force") args.output.force = cast<bool>(value, name, "a bool");
    else if (output && name == "hash_cache") args.output.hash_cache = cast<std::string>(value, name, "a folder");
    else if (output && name == "interface") args.bank.interface = cast<std::string>(value, name, "a string");
    else if (output && name == "allow_interface_changes") args.bank.allow_interface_changes = cast<bool>(value, name, "a bool");
    else if (const ParameterInfo* p = find_merge_parameter(name); p && p->type == ParameterInfo::Type::kNumber)
      args.numbers[name] = cast<double>(value, name, "a number");
    else if (p && p->type == ParameterInfo::Type::kChoice)
      args.choices[name] = cast<std::string>(value, name, "a string");
    else
      throw_usage("unknown keyword argument '" + name + "' (pwmerge.methods() lists every method's parameters)");
  }
}

}  // namespace pwmerge::python
