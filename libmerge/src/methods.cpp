#include <pwmerge/methods.h>

#include <pwmerge/error.h>
#include <pwmerge/breadcrumbs.h>
#include <pwmerge/cart.h>
#include <pwmerge/dare.h>
#include <pwmerge/della.h>
#include <pwmerge/magnitude_prune.h>
#include <pwmerge/model_stock.h>
#include <pwmerge/nonlinear_operators.h>
#include <pwmerge/nuslerp.h>
#include <pwmerge/router.h>
#include <pwmerge/slerp.h>

#include <algorithm>
#include <charconv>
#include <cmath>

namespace pwmerge {
namespace {

using Type = ParameterInfo::Type;

ParameterInfo number(std::string name, double default_value, std::optional<double> minimum, bool minimum_exclusive,
                     std::optional<double> maximum, std::string help) {
  ParameterInfo p;
  p.name = std::move(name);
  p.default_value = default_value;
  p.minimum = minimum;
  p.minimum_exclusive = minimum_exclusive;
  p.maximum = maximum;
  p.help = std::move(help);
  return p;
}

ParameterInfo choice(std::string name, std::vector<std::string> choices, std::string help) {
  ParameterInfo p;
  p.name = std::move(name);
  p.type = Type::kChoice;
  p.default_value = choices.front();
  p.choices = std::move(choices);
  p.help = std::move(help);
  return p;
}

ParameterInfo other(std::string name, Type type, Json default_value, std::string help) {
  ParameterInfo p;
  p.name = std::move(name);
  p.type = type;
  p.default_value = std::move(default_value);
  p.help = std::move(help);
  return p;
}

std::vector<ParameterInfo> build_parameters() {
  ParameterInfo seed = number("seed", 0, 0.0, false, std::nullopt,
                              "key of the random draws (counter-based: the same seed gives the same bytes on any machine and thread count)");
  seed.type = Type::kInteger;
  seed.default_value = 0;  // an integer, not 0.0
  return {
      other("lambda", Type::kNumbers, 1.0,
            "Scale of the merged update: one value, a list 0.1,0.5,0.8 or a range 0.1:1.0:0.1 (one output per value in "
            "OUT/lambda-<value>/). The paper's validated values: 0.8 for ties, 0.3 for tsv, 0.4 for iso-cts"),
      other("weights", Type::kNumbers, nullptr, "Per-expert weights w1,w2,... in expert order (default all 1)"),
      choice("space", {"core", "weight", "knots"},
             "core: merge the Core Space cores (exact, fast); weight: merge the dense updates as the original papers do; knots: "
             "merge the KnOTS objects s V_t = U^T dW_t of one SVD of the concatenated updates (elementwise methods)"),
      number("density", 0.2, 0.0, true, 1.0, "fraction of entries kept (the keep probability for dare, della) per expert"),
      number("gamma", 0.01, 0.0, false, 1.0, "fraction of largest-magnitude outliers dropped per expert"),
      number("epsilon", 0.15, 0.0, true, 0.5, "half-width of the keep-probability window around density"),
      number("beta", 0.1, 0.0, false, std::nullopt, "scale of the summed rank-reduced deviations"),
      number("rank_fraction", 0.04, 0.0, true, 1.0, "truncation rank as a fraction of min(rows, cols)"),
      number("t", 0.5, 0.0, false, 1.0, "interpolation position: 0 gives the first expert, 1 the second"),
      choice("sign_method", {"mass", "count"}, "elect signs by the sum of values (mass) or of their signs (count)"),
      choice("rescale", {"inverse", "l1", "none"},
             "survivors divided by their keep probability (inverse: the papers, PEFT), scaled to the expert's L1 norm (l1: "
             "mergekit's default), or left as they are (none)"),
      number("common_fraction", 0.8, 0.0, true, 1.0, "share of the common subspace"),
      number("ridge", 1e-4, 0.0, true, std::nullopt, "ridge on the token-normalised correlation G/N"),
      seed,
      other("select", Type::kText, "adaptive", "Expert set: adaptive (k* from leave-one-layer-out stability), top1, top2 or top=N"),
      other("layers", Type::kText, kDefaultScoringLayers, "Scoring layers: a regex matched against whole module names"),
      choice("score", {"normalized", "raw"}, "normalized: ||dW H||^2 / (||dW||^2 ||H||^2); raw: ||dW H||^2"),
      choice("proj", {"k", "v", "kv"}, "Scored projection beside each scoring layer: k (key), v (value) or kv (both, added per layer)"),
      choice("score_precision", {"f32", "bf16"},
             "f32: exact fp32 products; bf16: context and factors rounded to bf16, products summed in fp32 by AVX512-BF16 "
             "(about twice the rate, on CPUs that have it; close scores may then rank otherwise)"),
  };
}

// A static method (`pwmerge static`), exact in both spaces unless said otherwise.
MethodInfo static_method(std::string name, MergeMethod method, MatrixOperator apply, std::string summary,
                         std::vector<std::string> parameters, std::string reference) {
  MethodInfo m;
  m.name = std::move(name);
  m.summary = std::move(summary);
  m.command = "static";
  m.parameters = std::move(parameters);
  m.spaces = {"core", "weight"};
  m.reference = std::move(reference);
  m.method = method;
  m.apply = apply;
  return m;
}

// An elementwise operator: also offered in the KnOTS space.
MethodInfo elementwise(MethodInfo m) {
  m.spaces.push_back("knots");
  return m;
}

// Operators that take Core Space cores from their factors (OperatorInput::tensors empty).
MethodInfo from_factors(MethodInfo m) {
  m.cores_from_factors = true;
  return m;
}

MethodInfo with_defaults(MethodInfo m, std::vector<std::pair<std::string, Json>> defaults) {
  m.defaults = std::move(defaults);
  return m;
}

MethodInfo randomised(MethodInfo m) {
  m.random = true;
  return m;
}

MethodInfo checked(MethodInfo m, std::string (*check)(const MergeOptions&, std::size_t)) {
  m.check = check;
  return m;
}

std::string della_check(const MergeOptions& o, std::size_t) { return della_window_problem(*o.density, *o.epsilon); }

std::string experts_check(std::size_t expert_count, std::size_t minimum, std::size_t maximum, const char* method) {
  if (expert_count >= minimum && expert_count <= maximum) return "";
  return "experts = " + std::to_string(expert_count) + ": " + method + " needs " +
         (minimum == maximum ? std::to_string(minimum) : "at least " + std::to_string(minimum));
}

MethodInfo slerp_method() {
  MethodInfo m = checked(with_defaults(static_method("slerp", MergeMethod::kSlerp, slerp_operator,
                                                     "spherical interpolation of two experts' full weights W0 + dW_t at position t (needs --base)",
                                                     {"lambda", "space", "t"}, "arcee-ai/mergekit merge_methods/slerp.py"),
                                       {{"space", "weight"}}),
                         [](const MergeOptions&, std::size_t k) { return experts_check(k, 2, 2, "slerp"); });
  m.spaces = {"weight"};
  m.needs_base = true;
  return m;
}

std::vector<MethodInfo> build_methods() {
  MethodInfo wa = static_method("wa", MergeMethod::kWA, nullptr,
                                "weighted average: lambda sum_t w_t dW_t / sum_t w_t (the mean when all weights are 1)", {"lambda", "weights"},
                                "uniform weight averaging (model soups: Wortsman et al., ICML 2022)");
  wa.linear = true;
  MethodInfo ta = static_method("ta", MergeMethod::kTA, nullptr, "task arithmetic: lambda sum_t w_t dW_t", {"lambda", "weights"},
                                "Editing Models with Task Arithmetic (Ilharco et al., ICLR 2023)");
  ta.linear = true;
  MethodInfo ssr = static_method("ssr", MergeMethod::kSSR, nullptr,
                                 "SSR-Merge: a ridge regression of the experts' outputs on calibration inputs (needs --calib)",
                                 {"lambda", "ridge"}, "SSR-Merge (Wei et al., ICML 2026, arXiv 2606.10617; ssr_merge/core.py)");
  ssr.spaces = {"core"};
  ssr.needs_calibration = true;
  MethodInfo routed;
  routed.name = "context-guided";
  routed.summary = "route from the initial context: score each expert, keep a sparse set, merge it weighted";
  routed.command = "route";
  routed.parameters = {"select", "layers", "score", "proj", "score_precision"};
  routed.spaces = {"core"};
  routed.linear = true;
  routed.needs_context = true;
  routed.reference = "PolicyWeave, \"Train Together or Merge Later?\" (ICLR 2027 submission)";
  const std::string mergekit = "arcee-ai/mergekit (mergekit/sparsify.py, merge_methods/registry.py)";
  return {
      wa,
      ta,
      from_factors(elementwise(static_method(
          "ties", MergeMethod::kTIES, ties_operator, "trim each expert to its largest entries, elect a sign per entry, average the agreeing ones",
          {"lambda", "space", "density", "sign_method"},
          "TIES-Merging (Yadav et al., NeurIPS 2023); in Core Space as Panariello, Marczak et al. (NeurIPS 2025, arXiv 2509.17786)"))),
      from_factors(static_method("iso-c", MergeMethod::kISOC, iso_c_operator, "isotropic merge: the spectrum of the summed update flattened to its mean",
                                 {"lambda", "space"}, "No Task Left Behind: Isotropic Model Merging (Marczak et al., ICML 2025; danielm1405/iso-merging)")),
      from_factors(static_method("iso-cts", MergeMethod::kISOCTS, iso_cts_operator,
                                 "isotropic merge of a common subspace plus each expert's task-specific directions", {"lambda", "space", "common_fraction"},
                                 "No Task Left Behind: Isotropic Model Merging (Marczak et al., ICML 2025; danielm1405/iso-merging)")),
      from_factors(static_method("tsv", MergeMethod::kTSV, tsv_operator, "task singular vectors: each expert's top singular triplets, decorrelated",
                                 {"lambda", "space"}, "Task Singular Vectors (Gargiulo et al., CVPR 2025; TSVM_utils.py)")),
      from_factors(elementwise(static_method("magnitude-prune", MergeMethod::kMagnitudePrune, magnitude_prune_operator,
                                "keep each expert's floor(density N) largest-magnitude entries, then the weighted sum (no rescale)",
                                {"lambda", "space", "density", "weights"},
                                "PEFT's magnitude_prune (huggingface/peft, src/peft/utils/merge_utils.py)"))),
      randomised(with_defaults(
          from_factors(elementwise(static_method("dare", MergeMethod::kDare, dare_operator,
                        "drop each entry with probability 1 - density, rescale survivors by 1/density, then the weighted sum",
                        {"lambda", "space", "density", "rescale", "seed", "weights"},
                        "DARE (Yu et al., ICML 2024; yule-BUAA/MergeLM); PEFT's dare_linear (src/peft/utils/merge_utils.py)"))),
          {{"density", 0.7}})),
      randomised(with_defaults(
          from_factors(elementwise(static_method("dare-ties", MergeMethod::kDareTies, dare_ties_operator,
                        "DARE's drop and rescale in place of TIES's trim, then TIES's election and disjoint mean",
                        {"lambda", "space", "density", "sign_method", "rescale", "seed", "weights"},
                        "DARE (Yu et al., ICML 2024); PEFT's dare_ties (src/peft/utils/merge_utils.py)"))),
          {{"density", 0.7}})),
      with_defaults(from_factors(elementwise(static_method("breadcrumbs", MergeMethod::kBreadcrumbs, breadcrumbs_operator,
                                  "drop each expert's largest-magnitude outliers (gamma) and its smallest entries, keep density, weighted sum",
                                  {"lambda", "space", "density", "gamma", "weights"},
                                  "Model Breadcrumbs (Davari & Belilovsky, ECCV 2024); " + mergekit))),
                    {{"density", nullptr}}),
      with_defaults(from_factors(elementwise(static_method("breadcrumbs-ties", MergeMethod::kBreadcrumbsTies, breadcrumbs_ties_operator,
                                  "Breadcrumbs' band, then a sign elected from the weighted values and the agreeing ones summed",
                                  {"lambda", "space", "density", "gamma", "weights"},
                                  "Model Breadcrumbs (Davari & Belilovsky, ECCV 2024); " + mergekit))),
                    {{"density", nullptr}}),
      checked(randomised(with_defaults(
                  from_factors(elementwise(static_method("della", MergeMethod::kDella, della_operator,
                                "keep each entry with a probability rising with its magnitude rank in its row, rescale by 1/p, weighted sum",
                                {"lambda", "space", "density", "epsilon", "rescale", "seed", "weights"},
                                "DELLA-Merging (Deep et al., 2024; declare-lab/della); mergekit's della_linear"))),
                  {{"density", nullptr}})),
              della_check),
      checked(randomised(with_defaults(
                  from_factors(elementwise(static_method("della-ties", MergeMethod::kDellaTies, della_ties_operator,
                                "DELLA's drop, then a sign elected from the weighted values and the agreeing ones averaged by weight",
                                {"lambda", "space", "density", "epsilon", "rescale", "seed", "weights"},
                                "DELLA-Merging (Deep et al., 2024; declare-lab/della); mergekit's della"))),
                  {{"density", nullptr}})),
              della_check),
      from_factors(static_method("cart", MergeMethod::kCart, cart_operator,
                                 "the experts' average plus beta times the sum of each deviation's rank-k truncation",
                                 {"lambda", "space", "rank_fraction", "beta"},
                                 "CART (Choi et al., arXiv 2412.12153); apanariello4/core-space-merging task_merger.py")),
      checked(from_factors(static_method("model-stock", MergeMethod::kModelStock, model_stock_operator,
                                         "the mean update scaled by t = K c / (1 + (K - 1) c), c the experts' mean pairwise cosine",
                                         {"lambda", "space"}, "Model Stock (Jang et al., ECCV 2024); arcee-ai/mergekit merge_methods/model_stock.py")),
              [](const MergeOptions&, std::size_t k) { return experts_check(k, 2, ~std::size_t{0}, "model-stock"); }),
      checked(static_method("nuslerp", MergeMethod::kNuSlerp, nuslerp_operator,
                            "spherical interpolation of two experts' updates at position t", {"lambda", "space", "t"},
                            "arcee-ai/mergekit merge_methods/nuslerp.py (task-vector SLERP)"),
              [](const MergeOptions&, std::size_t k) { return experts_check(k, 2, 2, "nuslerp"); }),
      slerp_method(),
      ssr,
      routed,
  };
}

}  // namespace

std::string ParameterInfo::flag() const {
  std::string f = "--" + name;
  for (auto& c : f)
    if (c == '_') c = '-';
  return f;
}

std::string ParameterInfo::range_text() const {
  if (minimum && maximum)
    return std::string(minimum_exclusive ? "(" : "[") + number_text(*minimum) + ", " + number_text(*maximum) +
           (maximum_exclusive ? ")" : "]");
  if (minimum) return std::string(minimum_exclusive ? "> " : ">= ") + number_text(*minimum);
  if (maximum) return std::string(maximum_exclusive ? "< " : "<= ") + number_text(*maximum);
  return "";
}

std::string ParameterInfo::check(double value) const {
  const bool below = minimum && (minimum_exclusive ? !(value > *minimum) : !(value >= *minimum));
  const bool above = maximum && (maximum_exclusive ? !(value < *maximum) : !(value <= *maximum));
  if (std::isfinite(value) && !below && !above) return "";
  const std::string range = range_text();
  const std::string phrase = range.empty() ? "" : (range.front() == '(' || range.front() == '[' ? " in " : " ") + range;
  return name + " = " + number_text(value) + ": must be " + (std::isfinite(value) ? phrase.substr(1) : "a finite number" + phrase);
}

Json ParameterInfo::to_json() const {
  static constexpr const char* kTypes[] = {"number", "numbers", "choice", "text", "integer"};
  Json j = {{"name", name}, {"flag", flag()}, {"type", kTypes[static_cast<int>(type)]}, {"default", default_value}};
  if (const std::string r = range_text(); !r.empty()) j["range"] = r;
  if (!choices.empty()) j["choices"] = choices;
  j["help"] = help;
  return j;
}

bool MethodInfo::takes(std::string_view parameter) const {
  return std::find(parameters.begin(), parameters.end(), parameter) != parameters.end();
}

Json MethodInfo::default_of(std::string_view parameter) const {
  for (const auto& [overridden, value] : defaults)
    if (overridden == parameter) return value;
  return find_merge_parameter(parameter)->default_value;
}

Json MethodInfo::to_json() const {
  Json params = Json::array();
  for (const auto& parameter : parameters) {
    Json p = find_merge_parameter(parameter)->to_json();
    p["default"] = default_of(parameter);
    params.push_back(std::move(p));
  }
  return {{"name", name},          {"summary", summary},
          {"command", command},    {"parameters", params},
          {"spaces", spaces},      {"linear", linear},
          {"needs_calibration", needs_calibration}, {"needs_context", needs_context}, {"needs_base", needs_base},
          {"random", random},      {"reference", reference}};
}

const std::vector<ParameterInfo>& merge_parameters() {
  static const std::vector<ParameterInfo> parameters = build_parameters();
  return parameters;
}

const std::vector<MethodInfo>& merge_methods() {
  static const std::vector<MethodInfo> methods = [] {
    std::vector<MethodInfo> m = build_methods();
    for (const auto& method : m) {
      for (const auto& p : method.parameters) PWM_ASSERT(find_merge_parameter(p) != nullptr);
      for (const auto& d : method.defaults) PWM_ASSERT(method.takes(d.first));
      PWM_ASSERT((method.apply != nullptr) == (method.command == "static" && !method.linear && !method.needs_calibration));
    }
    return m;
  }();
  return methods;
}

const ParameterInfo* find_merge_parameter(std::string_view name) {
  for (const auto& p : merge_parameters())
    if (p.name == name) return &p;
  return nullptr;
}

const MethodInfo* find_merge_method(std::string_view name) {
  for (const auto& m : merge_methods())
    if (m.name == name) return &m;
  return nullptr;
}

const MethodInfo& method_info(MergeMethod method) {
  for (const auto& m : merge_methods())
    if (m.method == method) return m;
  PWM_ASSERT(false);
  return merge_methods().front();
}

std::vector<std::string> merge_method_names(std::string_view command) {
  std::vector<std::string> out;
  for (const auto& m : merge_methods())
    if (m.command == command) out.push_back(m.name);
  return out;
}

}  // namespace pwmerge
