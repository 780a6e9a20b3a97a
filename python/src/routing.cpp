// pwmerge.Bank (an opened expert bank and the merged factors of one module), pwmerge.Router
// and the Decision it returns: the context-guided merge in-process, for a robot runtime's loop.
#include "bindings.h"

#include "calls.h"
#include "commands.h"
#include "convert.h"
#include "errors.h"
#include "kwargs.h"
#include "method_options.h"
#include "router_args.h"

#include <pwmerge/formats/dtype.h>
#include <pwmerge/router.h>
#include <pwmerge/static_merge.h>

#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <algorithm>
#include <cstring>

namespace pwmerge::python {
namespace py = pybind11;
using namespace pybind11::literals;
namespace {

using RowMajor = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

py::array_t<double> to_numpy(const Eigen::MatrixXd& m) {
  const RowMajor rows = m;
  py::array_t<double> out({rows.rows(), rows.cols()});
  std::memcpy(out.mutable_data(), rows.data(), sizeof(double) * static_cast<std::size_t>(rows.size()));
  return out;
}

struct Bank {
  cli::BankInputs in;
  std::vector<std::string> names;

  const BankModule& module(const std::string& name) const {
    for (const auto& m : in.bank->modules())
      if (m.module == name) return m;
    throw_usage("no expert adapts module '" + name + "' (Bank.modules lists them)");
  }
};

std::unique_ptr<Bank> open_bank(const py::object& experts, const std::optional<std::string>& base, const std::string& interface,
                                bool allow_interface_changes) {
  cli::BankArgs args;
  set_experts(args, experts);
  if (base) args.base = *base;
  args.interface = interface;
  args.allow_interface_changes = allow_interface_changes;
  auto bank = std::make_unique<Bank>();
  bank->in = long_call([&] { return cli::open_bank_inputs(args); });
  bank->names = cli::expert_names(*bank->in.bank);
  return bank;
}

// update(module, method, **params): dW = B A of one module, lambda applied, in the base
// tensor's layout (what the compiler folds or writes as the merged adapter's factors).
py::tuple module_update(const Bank& bank, const std::string& module, const std::string& method, const py::kwargs& params) {
  cli::StaticArgs args;
  args.method = method;
  set_static_options(args, params, false);
  const MergeOptions options = cli::merge_options_of(args);
  if (options.lambdas.size() != 1) throw_usage("lambda: update() takes one value");
  std::string error;
  if (!options.is_valid(bank.in.bank->size(), &error)) throw_usage(cli::with_flag_names(error));
  const BankModule& m = bank.module(module);
  const LowRankUpdate factors = long_call([&] {
    const std::unique_ptr<Merge> merge = cli::make_merge(bank.in, options, nullptr, 1);
    ModuleUpdate update = merge->update(m);
    LowRankUpdate out = update.is_dense() ? truncate_dense(update.dense, static_cast<Eigen::Index>(merge->rank(m)), nullptr)
                                          : std::move(update.low_rank);
    out.b *= options.lambdas.front();
    return out;
  });
  return py::make_tuple(to_numpy(factors.b), to_numpy(factors.a));
}

// The context as the router reads it: float32 C-contiguous arrays in place; float16 / float64
// converted; uint16 read as bfloat16 bits. `keep` holds converted arrays for the call.
LayerContext layer_context(const py::handle& value, const std::string& layer, std::uint64_t* tokens, std::vector<py::object>& keep,
                           std::vector<std::vector<float>>& decoded) {
  const std::string what = layer.empty() ? "context" : "context[" + layer + "]";
  py::array array = py::array::ensure(value);
  if (!array || array.ndim() != 2) throw_usage(what + ": expected a 2-D array [tokens, width]");
  const auto p = static_cast<std::uint64_t>(array.shape(0)), width = static_cast<std::uint64_t>(array.shape(1));
  if (*tokens != 0 && p != *tokens) throw_usage(what + ": " + std::to_string(p) + " tokens, the other contexts have " + std::to_string(*tokens));
  *tokens = p;
  LayerContext out;
  out.layer = layer;
  out.width = width;
  if (array.dtype().is(py::dtype::of<std::uint16_t>())) {
    const auto bits = py::array_t<std::uint16_t, py::array::c_style | py::array::forcecast>::ensure(array);
    std::vector<float>& values = decoded.emplace_back(p * width);
    // The decoder a BF16 context file goes through, so both give the router the same floats.
    decode_to_float(Dtype::kBF16, std::as_bytes(std::span<const std::uint16_t>(bits.data(), values.size())), values);
    out.borrowed = values;
    return out;
  }
  const char kind = array.dtype().kind();
  if (kind != 'f') throw_usage(what + ": expected float32, float16, float64 or bfloat16 bits as uint16, got " + py::str(array.dtype()).cast<std::string>());
  const auto floats = py::array_t<float, py::array::c_style | py::array::forcecast>::ensure(array);  // the same array when it already is
  keep.push_back(floats);
  out.borrowed = std::span<const float>(floats.data(), p * width);
  return out;
}

struct Decision {
  RoutingDecision decision;
  std::vector<std::string> names;
  py::object to_dict() const { return to_python(decision.to_json(names)); }
  std::vector<std::string> named(const std::vector<std::size_t>& experts) const {
    std::vector<std::string> out;
    for (std::size_t e : experts) out.push_back(names[e]);
    return out;
  }
};

struct PyRouter {
  Router router;
  std::vector<std::string> names;

  Decision route(const py::object& context, const py::object& mask, unsigned threads) const {
    EpisodeContext episode;
    std::vector<py::object> keep;
    std::vector<std::vector<float>> decoded;  // bf16 contexts, decoded (a vector's buffer stays put when moved)
    if (py::isinstance<py::dict>(context)) {
      std::vector<std::pair<std::string, py::object>> layers;
      for (const auto& [name, value] : context.cast<py::dict>()) layers.emplace_back(name.cast<std::string>(), py::reinterpret_borrow<py::object>(value));
      std::sort(layers.begin(), layers.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
      if (layers.empty()) throw_usage("context: an empty dict");
      for (const auto& [name, value] : layers) episode.layers.push_back(layer_context(value, name, &episode.tokens, keep, decoded));
    } else {
      episode.layers.push_back(layer_context(context, "", &episode.tokens, keep, decoded));
    }
    if (!mask.is_none()) {
      const auto valid = py::array_t<std::uint8_t, py::array::c_style | py::array::forcecast>::ensure(mask);
      if (!valid || valid.ndim() != 1) throw_usage("mask: expected a 1-D array of booleans, one per token");
      episode.mask.assign(valid.data(), valid.data() + valid.size());
    }
    Decision out;
    out.names = names;
    {
      py::gil_scoped_release unlocked;
      out.decision = router.route(episode, threads);
    }
    return out;
  }
};

std::unique_ptr<PyRouter> make_router(const Bank& bank, const std::string& select, const std::optional<std::string>& layers,
                                      const std::string& score, const std::string& proj, const std::string& precision) {
  cli::RouterArgs args;
  args.select = select;
  if (layers) args.layers = *layers;
  args.score = score;
  args.proj = proj;
  args.score_precision = precision;
  const RouterOptions options = cli::router_options_from(args);
  std::string error;
  if (!options.is_valid(bank.in.bank->size(), &error)) throw_usage(error);
  auto out = std::make_unique<PyRouter>(PyRouter{long_call([&] { return Router::build(*bank.in.bank, options); }), bank.names});
  return out;
}

}  // namespace

void bind_routing(py::module_& m) {
  m.def(
      "_reads_in_place",
      [](const py::object& context) {
        std::uint64_t tokens = 0;
        std::vector<py::object> keep;
        std::vector<std::vector<float>> decoded;
        const LayerContext layer = layer_context(context, "", &tokens, keep, decoded);
        return static_cast<const void*>(layer.borrowed.data()) == py::array::ensure(context).data();
      },
      "context"_a, "Whether Router.route reads this [tokens, width] array where it lies, without a copy (for the tests).");

  py::class_<Bank>(m, "Bank", "An opened bank of LoRA experts: read-only, checked against the base and the frozen action interface.")
      .def(py::init(&open_bank), "experts"_a, "base"_a = py::none(), "interface"_a = "auto", "allow_interface_changes"_a = false,
           "experts: a folder of expert folders, a list of folders or {name: folder}; base: the base checkpoint folder (optional).")
      .def_property_readonly("experts", [](const Bank& b) { return b.names; }, "The experts' names, in input order.")
      .def_property_readonly(
          "modules",
          [](const Bank& b) {
            std::vector<std::string> names;
            for (const auto& module : b.in.bank->modules()) names.push_back(module.module);
            return names;
          },
          "The adapted modules' names.")
      .def("update", &module_update, "module"_a, "method"_a = "ta",
           "The merged update of one module as numpy factors (B [out, rank], A [rank, in]), lambda applied: dW = B @ A in the base "
           "tensor's layout. Keywords as pwmerge.static's merge parameters.")
      .def("__len__", [](const Bank& b) { return b.in.bank->size(); });

  py::class_<Decision>(m, "Decision", "One routing decision: the experts kept and their weights, with the scores behind them.")
      .def_property_readonly("k", [](const Decision& d) { return d.decision.k; })
      .def_property_readonly("selected", [](const Decision& d) { return d.named(d.decision.selected); }, "Names of the kept experts, best first.")
      .def_property_readonly("weights", [](const Decision& d) { return d.decision.weights; }, "gamma of each kept expert, in `selected` order.")
      .def_property_readonly("scores", [](const Decision& d) { return d.decision.scores; }, "s_t per expert, in the bank's order.")
      .def_property_readonly("layer_scores", [](const Decision& d) { return d.decision.layer_scores; }, "e_{t,l}: [expert][layer].")
      .def_property_readonly("ranking", [](const Decision& d) { return d.named(d.decision.ranking); }, "Every expert's name, best first.")
      .def_property_readonly("leaders", [](const Decision& d) -> py::object {
                               return d.decision.leaders.empty() ? py::none() : py::cast(d.named(d.decision.leaders));
                             },
                             "The leave-one-out leader of each layer (adaptive selection), else None.")
      .def_property_readonly("coefficients", [](const Decision& d) { return d.decision.coefficients(); },
                             "gamma per expert in the bank's order, 0 for experts not kept.")
      .def("to_dict", &Decision::to_dict, "The decision as `pwmerge route --json` records it.")
      .def("__repr__", [](const Decision& d) { return "Decision(" + d.decision.to_json(d.names).dump() + ")"; });

  py::class_<PyRouter>(m, "Router", "The context-guided sparse merge's router (PolicyWeave): scores every expert on a context.")
      .def(py::init(&make_router), "bank"_a, "select"_a = "adaptive", "layers"_a = py::none(), "score"_a = "normalized", "proj"_a = "k",
           "precision"_a = "f32", py::keep_alive<1, 2>(),
           "select: adaptive, top1, top2 or top=N; layers: a regex of scoring layers (default GR00T N1.5's cross-attention key "
           "projections); score: normalized or raw; proj: k, v or kv; precision: f32 or bf16 (CPUs with AVX512-BF16).")
      .def_property_readonly("layers", [](const PyRouter& r) { return r.router.layer_names(); }, "The scoring layers.")
      .def("route", &PyRouter::route, "context"_a, "mask"_a = py::none(), "threads"_a = 1,
           "Route one episode: context a [tokens, width] array shared by every scoring layer, or {layer: array}; float32 is read in "
           "place, float16 / float64 converted, uint16 read as bfloat16 bits. mask: one bool per token (True = valid). The "
           "decision is the one `pwmerge route` makes on the same tokens, bit for bit.");
}

}  // namespace pwmerge::python
