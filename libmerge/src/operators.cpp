#include <pwmerge/operators.h>

#include <pwmerge/error.h>
#include <pwmerge/methods.h>

#include <algorithm>
#include <charconv>
#include <cstdio>
#include <cstdlib>
#include <cmath>
#include <numeric>

namespace pwmerge {

std::string number_text(double v) {
  char buf[64];
  const auto r = std::to_chars(buf, buf + sizeof buf, v);
  return std::string(buf, r.ptr);
}

namespace {

double parse_double(const std::string& text, const std::string& flag) {
  double value = 0;
  const auto r = std::from_chars(text.data(), text.data() + text.size(), value);
  if (text.empty() || r.ec != std::errc() || r.ptr != text.data() + text.size() || !std::isfinite(value))
    throw_error(ErrorCategory::kUsage, "", flag + ": '" + text + "' is not a finite number");
  return value;
}

}  // namespace

const char* method_name(MergeMethod method) { return method_info(method).name.c_str(); }

std::optional<MergeMethod> parse_method(std::string_view name) {
  const MethodInfo* info = find_merge_method(name);
  return info ? info->method : std::nullopt;
}

bool is_linear(MergeMethod method) { return method_info(method).linear; }

const char* space_name(MergeSpace space) {
  switch (space) {
    case MergeSpace::kCore: return "core";
    case MergeSpace::kWeight: return "weight";
    case MergeSpace::kKnots: return "knots";
  }
  return "?";
}

std::optional<MergeSpace> parse_space(std::string_view name) {
  for (const MergeSpace s : {MergeSpace::kCore, MergeSpace::kWeight, MergeSpace::kKnots})
    if (name == space_name(s)) return s;
  return std::nullopt;
}

std::optional<double> MergeOptions::*numeric_option(std::string_view name) {
  if (name == "density") return &MergeOptions::density;
  if (name == "gamma") return &MergeOptions::gamma;
  if (name == "epsilon") return &MergeOptions::epsilon;
  if (name == "beta") return &MergeOptions::beta;
  if (name == "rank_fraction") return &MergeOptions::rank_fraction;
  if (name == "t") return &MergeOptions::t;
  if (name == "common_fraction") return &MergeOptions::common_fraction;
  if (name == "ridge") return &MergeOptions::ridge;
  return nullptr;
}

namespace {

constexpr std::pair<SignMethod, const char*> kSignMethods[] = {{SignMethod::kMass, "mass"}, {SignMethod::kCount, "count"}};
constexpr std::pair<Rescale, const char*> kRescales[] = {{Rescale::kInverse, "inverse"}, {Rescale::kL1, "l1"}, {Rescale::kNone, "none"}};

template <typename Enum, std::size_t N>
std::optional<std::string> text_of(const std::optional<Enum>& value, const std::pair<Enum, const char*> (&names)[N]) {
  if (!value) return std::nullopt;
  for (const auto& [v, text] : names)
    if (v == *value) return std::string(text);
  return std::nullopt;
}

template <typename Enum, std::size_t N>
bool set_from(std::optional<Enum>& field, std::string_view text, const std::pair<Enum, const char*> (&names)[N]) {
  for (const auto& [v, name] : names)
    if (text == name) {
      field = v;
      return true;
    }
  return false;
}

}  // namespace

std::optional<std::string> choice_text(const MergeOptions& o, std::string_view name) {
  if (name == "sign_method") return text_of(o.sign_method, kSignMethods);
  if (name == "rescale") return text_of(o.rescale, kRescales);
  return std::nullopt;
}

bool set_choice(MergeOptions& o, std::string_view name, std::string_view value) {
  if (name == "sign_method") return set_from(o.sign_method, value, kSignMethods);
  if (name == "rescale") return set_from(o.rescale, value, kRescales);
  return false;
}

namespace {

// Whether the parameter `name` is set in `o`: the one place that knows which field is which.
bool is_set(const MergeOptions& o, std::string_view name) {
  if (const auto field = numeric_option(name)) return (o.*field).has_value();
  if (choice_text(o, name)) return true;
  if (name == "seed") return o.seed.has_value();
  if (name == "weights") return !o.weights.empty();
  return false;  // lambda and space always have a value; the routing parameters are not merge options
}

void set_default(MergeOptions& o, std::string_view name, const Json& value) {
  if (value.is_null()) return;
  if (const auto field = numeric_option(name)) o.*field = value.get<double>();
  else if (value.is_string() && name != "space") PWM_ASSERT(set_choice(o, name, value.get<std::string>()));
  else if (name == "seed") o.seed = value.get<std::uint64_t>();
}

}  // namespace

MergeOptions MergeOptions::resolved() const {
  const MethodInfo& info = method_info(method);
  MergeOptions o = *this;
  for (const auto& name : info.parameters)
    if (!is_set(o, name)) set_default(o, name, info.default_of(name));
  if (!o.space) o.space = info.takes("space") ? *parse_space(info.default_of("space").get<std::string>()) : MergeSpace::kCore;
  return o;
}

bool MergeOptions::is_valid(std::size_t expert_count, std::string* error) const {
  auto fail = [&](const std::string& text) {
    if (error) *error = text;
    return false;
  };
  // Messages name the library's parameters (the registry's names, methods.h); the CLI puts its
  // flags in their place.
  const MethodInfo& info = method_info(method);
  const std::string name = info.name;
  if (expert_count == 0) return fail("experts = 0: at least one expert is needed");
  const MergeOptions o = resolved();
  const MergeSpace chosen = o.space.value();
  if (std::find(info.spaces.begin(), info.spaces.end(), space_name(chosen)) == info.spaces.end()) {
    std::string spaces;
    for (const auto& sp : info.spaces) spaces += (spaces.empty() ? "" : ", ") + sp;
    return fail(std::string("space ") + space_name(chosen) + " given with method " + name + ": " + name + " runs in " + spaces);
  }
  for (const auto& p : merge_parameters())
    if (is_set(*this, p.name) && !info.takes(p.name))
      return fail(p.name + " given with method " + name + ": " + name + " takes no " + p.name);
  if (lambdas.empty()) return fail("lambda is an empty list: at least one value is needed");
  for (const double l : lambdas)
    if (!std::isfinite(l)) return fail("lambda = " + number_text(l) + ": must be finite");
  for (const auto& p : info.parameters) {
    if (!is_set(o, p) && info.default_of(p).is_null() && p != "weights")
      return fail(p + ": " + name + " has no default, a value is needed");
    if (const auto field = numeric_option(p))
      if (const std::string problem = find_merge_parameter(p)->check(*(o.*field)); !problem.empty()) return fail(problem);
  }
  if (!weights.empty()) {
    if (weights.size() != expert_count)
      return fail("weights has " + std::to_string(weights.size()) + " values: one weight per expert (" + std::to_string(expert_count) +
                  ") is needed");
    for (std::size_t i = 0; i < weights.size(); ++i)
      if (!std::isfinite(weights[i])) return fail("weights[" + std::to_string(i) + "] = " + number_text(weights[i]) + ": must be finite");
    if (method == MergeMethod::kWA && std::accumulate(weights.begin(), weights.end(), 0.0) == 0.0)
      return fail("weights sum to 0: WA divides by the sum of the weights, which must not be 0");
  }
  if (info.check)
    if (const std::string problem = info.check(o, expert_count); !problem.empty()) return fail(problem);
  return true;
}

std::vector<double> expert_coefficients(const MergeOptions& options, std::size_t expert_count) {
  std::string error;
  PWM_ASSERT(options.is_valid(expert_count, &error));
  std::vector<double> w = options.weights.empty() ? std::vector<double>(expert_count, 1.0) : options.weights;
  const double denominator = options.method == MergeMethod::kWA ? std::accumulate(w.begin(), w.end(), 0.0) : 1.0;
  for (auto& c : w) c /= denominator;
  return w;
}

Eigen::MatrixXd linear_merge(const std::vector<Eigen::MatrixXd>& cores, const std::vector<double>& coefficient_of) {
  PWM_ASSERT(!cores.empty() && cores.size() == coefficient_of.size());
  Eigen::MatrixXd merged = Eigen::MatrixXd::Zero(cores.front().rows(), cores.front().cols());
  for (std::size_t i = 0; i < cores.size(); ++i) merged += coefficient_of[i] * cores[i];
  return merged;
}

std::vector<double> parse_lambda_list(const std::string& text, const std::string& flag) {
  std::vector<double> out;
  if (text.find(':') != std::string::npos) {
    const auto first = text.find(':'), second = text.find(':', first + 1);
    if (second == std::string::npos || text.find(':', second + 1) != std::string::npos)
      throw_error(ErrorCategory::kUsage, "", flag + ": a range is START:STOP:STEP, got '" + text + "'");
    const double start = parse_double(text.substr(0, first), flag);
    const double stop = parse_double(text.substr(first + 1, second - first - 1), flag);
    const double step = parse_double(text.substr(second + 1), flag);
    if (!(step > 0) || stop < start)
      throw_error(ErrorCategory::kUsage, "", flag + ": range '" + text + "' needs STEP > 0 and STOP >= START");
    // Count the points first and compute each as start + i*step, so no error accumulates;
    // the tolerance keeps STOP when (stop-start)/step is an integer up to rounding.
    const auto count = static_cast<long long>(std::floor((stop - start) / step + 1e-9)) + 1;
    if (count > 1000) throw_error(ErrorCategory::kUsage, "", flag + ": range '" + text + "' has more than 1000 values");
    for (long long i = 0; i < count; ++i) {
      // 12 significant digits, so 0.1:1.0:0.1 gives 0.3 and not 0.30000000000000004.
      char buf[32];
      std::snprintf(buf, sizeof buf, "%.12g", start + static_cast<double>(i) * step);
      out.push_back(std::strtod(buf, nullptr));
    }
    return out;
  }
  for (const double v : parse_number_list(text, flag)) {
    if (std::find(out.begin(), out.end(), v) != out.end())
      throw_error(ErrorCategory::kUsage, "", flag + ": value " + number_text(v) + " is listed twice");
    out.push_back(v);
  }
  return out;
}

std::vector<double> parse_number_list(const std::string& text, const std::string& flag) {
  std::vector<double> out;
  std::size_t start = 0;
  for (;;) {
    const auto comma = text.find(',', start);
    out.push_back(parse_double(text.substr(start, comma == std::string::npos ? std::string::npos : comma - start), flag));
    if (comma == std::string::npos) return out;
    start = comma + 1;
  }
}

std::string lambda_folder_name(double lambda) { return "lambda-" + number_text(lambda); }

}  // namespace pwmerge
