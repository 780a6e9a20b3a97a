#include <pwmerge/recipe.h>

#include <pwmerge/error.h>
#include <pwmerge/formats/pattern.h>
#include <pwmerge/methods.h>

#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <filesystem>
#include <map>
#include <set>

namespace pwmerge {
namespace fs = std::filesystem;
namespace {

// Reads one recipe file, naming FILE:LINE and the key in every refusal.
class RecipeReader {
 public:
  RecipeReader(std::string source, fs::path folder) : source_(std::move(source)), folder_(std::move(folder)) {}

  [[noreturn]] void fail(const YAML::Node& at, const std::string& key, const std::string& what) const { fail(at.Mark(), key, what); }
  [[noreturn]] void fail(const YAML::Mark& mark, const std::string& key, const std::string& what) const {
    const std::string where = mark.is_null() ? source_ : source_ + ":" + std::to_string(mark.line + 1);
    throw_error(ErrorCategory::kConfig, where, (key.empty() ? "" : "key '" + key + "': ") + what);
  }

  // The entries of a mapping, refusing repeated keys and keys outside `allowed`.
  std::vector<std::pair<std::string, YAML::Node>> mapping(const YAML::Node& node, const std::string& key, const std::set<std::string>& allowed) const {
    if (!node.IsMap()) fail(node, key, "must be a mapping of keys to values");
    std::vector<std::pair<std::string, YAML::Node>> out;
    std::set<std::string> seen;
    for (const auto& kv : node) {
      if (!kv.first.IsScalar()) fail(kv.first, key, "keys must be plain names");
      const std::string name = kv.first.Scalar();
      if (!seen.insert(name).second) fail(kv.first, name, "is given twice");
      if (!allowed.count(name)) fail(kv.first, name, "is not a recipe key here (expected one of " + list(allowed) + ")");
      out.emplace_back(name, kv.second);
    }
    return out;
  }

  const std::string& scalar(const YAML::Node& node, const std::string& key) const {
    if (!node.IsScalar()) fail(node, key, "must be a single value");
    return node.Scalar();
  }
  std::string text(const YAML::Node& node, const std::string& key) const {
    const std::string& s = scalar(node, key);
    if (s.empty()) fail(node, key, "must not be empty");
    return s;
  }
  double number(const YAML::Node& node, const std::string& key) const {
    const std::string& s = scalar(node, key);
    double v = 0;
    const auto r = std::from_chars(s.data(), s.data() + s.size(), v);
    if (s.empty() || r.ec != std::errc() || r.ptr != s.data() + s.size() || !std::isfinite(v))
      fail(node, key, "must be a finite number, got '" + s + "'");
    return v;
  }
  std::uint64_t integer(const YAML::Node& node, const std::string& key) const {
    const std::string& s = scalar(node, key);
    std::uint64_t v = 0;
    const auto r = std::from_chars(s.data(), s.data() + s.size(), v);
    if (s.empty() || r.ec != std::errc() || r.ptr != s.data() + s.size()) fail(node, key, "must be a non-negative integer, got '" + s + "'");
    return v;
  }
  bool boolean(const YAML::Node& node, const std::string& key) const {
    const std::string& s = scalar(node, key);
    if (s != "true" && s != "false") fail(node, key, "must be true or false, got '" + s + "'");
    return s == "true";
  }
  // A value or a list of values (a grid axis), each read by `one`.
  template <typename T, typename F>
  std::vector<T> axis(const YAML::Node& node, const std::string& key, F one) const {
    if (!node.IsSequence()) return {one(node)};
    if (node.size() == 0) fail(node, key, "is an empty list");
    std::vector<T> values;
    for (const auto& item : node) values.push_back(one(item));
    return values;
  }
  // A path as written, made absolute against the recipe's folder.
  std::string path(const YAML::Node& node, const std::string& key) const { return (folder_ / text(node, key)).lexically_normal().string(); }
  // A path, or a Hub id (org/name[@rev], one slash) when no such path exists: kept as written.
  std::string model(const YAML::Node& node, const std::string& key) const {
    const std::string s = text(node, key);
    std::error_code ec;
    const bool hub_like = std::count(s.begin(), s.end(), '/') == 1 && s.front() != '.' && s.front() != '/';
    return hub_like && !fs::exists(folder_ / s, ec) ? s : path(node, key);
  }

  const std::string& source() const { return source_; }

 private:
  static std::string list(const std::set<std::string>& names) {
    std::string out;
    for (const auto& n : names) out += (out.empty() ? "" : ", ") + n;
    return out;
  }
  std::string source_;
  fs::path folder_;
};

// One value of a merge parameter, as the registry types it.
struct ParameterValue {
  double number = 0;
  std::string choice;
  std::uint64_t integer = 0;
};

void apply(MergeOptions& options, const ParameterInfo& p, const ParameterValue& v) {
  if (p.name == "space") options.space = parse_space(v.choice);
  else if (p.type == ParameterInfo::Type::kChoice) PWM_ASSERT(set_choice(options, p.name, v.choice));
  else if (p.type == ParameterInfo::Type::kInteger) options.seed = v.integer;
  else options.*numeric_option(p.name) = v.number;
}

std::string value_text(const ParameterInfo& p, const ParameterValue& v) {
  if (p.type == ParameterInfo::Type::kChoice) return v.choice;
  if (p.type == ParameterInfo::Type::kInteger) return std::to_string(v.integer);
  return number_text(v.number);
}

// One value of parameter `p` of `method`, checked against the registry's range and choices.
ParameterValue read_value(const RecipeReader& in, const MethodInfo& method, const ParameterInfo& p, const YAML::Node& n) {
  const std::string& key = p.name;
  ParameterValue v;
  if (p.type == ParameterInfo::Type::kChoice) {
    v.choice = in.text(n, key);
    if (std::find(p.choices.begin(), p.choices.end(), v.choice) == p.choices.end()) in.fail(n, key, "'" + v.choice + "' is not one of " + p.range_text());
    if (p.name == "space" && std::find(method.spaces.begin(), method.spaces.end(), v.choice) == method.spaces.end())
      in.fail(n, key, method.name + " does not run in space " + v.choice);
  } else if (p.type == ParameterInfo::Type::kInteger) {
    v.integer = in.integer(n, key);
  } else {
    v.number = in.number(n, key);
    if (const std::string problem = p.check(v.number); !problem.empty()) in.fail(n, key, problem);
  }
  return v;
}

struct Axis {
  const ParameterInfo* parameter;
  std::vector<ParameterValue> values;
};

// A folder-name piece of a value: characters outside [A-Za-z0-9._-] (a layers regex) become '_'.
std::string name_piece(std::string text) {
  for (auto& c : text)
    if (!std::isalnum(static_cast<unsigned char>(c)) && c != '.' && c != '_' && c != '-') c = '_';
  return text;
}

// Steps `at` through the product of axes of the given sizes, the first slowest; false at the end.
bool next_point(std::vector<std::size_t>& at, const std::vector<std::size_t>& sizes) {
  std::size_t i = at.size();
  while (i > 0 && ++at[i - 1] == sizes[i - 1]) at[--i] = 0;
  return i > 0;
}

// A context-guided entry: the router's options and the episode are its axes (select, layers,
// score, proj, score_precision, episode, in that order), lambda as for static entries.
void expand_route_entry(const RecipeReader& in, const YAML::Node& entry, std::size_t index, const MethodInfo& method, Recipe& recipe) {
  const std::vector<std::string> order = {"select", "layers", "score", "proj", "score_precision", "episode"};
  std::map<std::string, std::vector<std::string>> axes;  // as text; checked below
  std::vector<double> lambdas = {1.0};
  bool lambda_given = false;
  for (const auto& [key, value] :
       in.mapping(entry, "merges[]", {"method", "select", "layers", "score", "proj", "score_precision", "episode", "lambda"})) {
    if (key == "method") continue;
    if (key == "lambda") {
      lambdas = in.axis<double>(value, key, [&](const YAML::Node& n) { return in.number(n, key); });
      lambda_given = true;
      if (std::set<double>(lambdas.begin(), lambdas.end()).size() != lambdas.size()) in.fail(value, key, "lists a value twice");
      continue;
    }
    axes[key] = in.axis<std::string>(value, key, [&](const YAML::Node& n) {
      const std::string text = in.text(n, key);
      if (key == "episode") in.integer(n, key);
      else if (key == "select" && !Selection::parse(text)) in.fail(n, key, "'" + text + "' is not adaptive, top1, top2 or top=N with N >= 1");
      else if (key == "score" || key == "proj" || key == "score_precision") {
        const auto& choices = find_merge_parameter(key)->choices;
        if (std::find(choices.begin(), choices.end(), text) == choices.end()) in.fail(n, key, "'" + text + "' is not one of " + find_merge_parameter(key)->range_text());
      }
      return text;
    });
  }
  if (!axes.count("episode")) in.fail(entry, "episode", "is missing: a route entry merges the decision of one episode (or a list of them)");
  std::vector<std::string> keys;
  std::vector<std::size_t> sizes;
  for (const auto& k : order)
    if (axes.count(k)) keys.push_back(k), sizes.push_back(axes[k].size());
  std::vector<std::size_t> at(keys.size(), 0);
  do {
    RecipeUnit unit;
    unit.entry = index;
    unit.line = entry.Mark().line + 1;
    unit.method = method.name;
    unit.options.lambdas = lambdas;
    RecipeRoute route;
    unit.name = method.name;
    for (std::size_t i = 0; i < keys.size(); ++i) {
      const std::string& v = axes[keys[i]][at[i]];
      if (keys[i] == "select") route.options.selection = *Selection::parse(v);
      else if (keys[i] == "layers") route.options.layers = v;
      else if (keys[i] == "score") route.options.score = v == "raw" ? ScoreKind::kRaw : ScoreKind::kNormalized;
      else if (keys[i] == "proj") route.options.projection = v == "v" ? ScoreProjection::kValue : v == "kv" ? ScoreProjection::kKeyValue : ScoreProjection::kKey;
      else if (keys[i] == "score_precision") route.options.precision = v == "bf16" ? ScorePrecision::kBf16 : ScorePrecision::kF32;
      else route.episode = std::stoull(v);
      unit.name += "-" + keys[i] + "-" + name_piece(v);
    }
    if (lambda_given && lambdas.size() == 1) unit.name += "-lambda-" + number_text(lambdas.front());
    unit.lambda_subfolders = lambdas.size() > 1;
    unit.route = route;
    recipe.units.push_back(std::move(unit));
  } while (next_point(at, sizes));
}

// The units of one merge entry: the product of its axes, the first axis slowest.
void expand_entry(const RecipeReader& in, const YAML::Node& entry, std::size_t index, const std::vector<double>& weights,
                  std::size_t expert_count, Recipe& recipe) {  // expert_count 0: not known yet
  if (!entry.IsMap()) in.fail(entry, "merges[]", "must be a mapping with a method");
  const YAML::Node keys_node = entry["method"];
  if (!keys_node) in.fail(entry, "method", "is missing: every merge entry names its method");
  const std::string method_name_text = in.text(keys_node, "method");
  const MethodInfo* method = find_merge_method(method_name_text == "route" ? "context-guided" : method_name_text);
  if (!method) in.fail(keys_node, "method", "'" + method_name_text + "' is not a merge method (`pwmerge methods` lists them)");
  if (method->command == "route") return expand_route_entry(in, entry, index, *method, recipe);
  std::set<std::string> allowed = {"method", "overrides"};
  for (const auto& p : method->parameters)
    if (p != "weights") allowed.insert(p);
  std::vector<Axis> axes;
  std::optional<YAML::Node> overrides_node;
  std::vector<double> lambdas = {1.0};
  bool lambda_given = false;
  for (const auto& [key, value] : in.mapping(entry, "merges[]", allowed)) {
    if (key == "method") continue;
    if (key == "lambda") {
      lambdas = in.axis<double>(value, key, [&](const YAML::Node& n) { return in.number(n, key); });
      lambda_given = true;
      std::set<double> distinct(lambdas.begin(), lambdas.end());
      if (distinct.size() != lambdas.size()) in.fail(value, key, "lists a value twice");
      continue;
    }
    if (key == "overrides") {
      overrides_node = value;
      continue;
    }
    const ParameterInfo& p = *find_merge_parameter(key);
    Axis a{&p, {}};
    a.values = in.axis<ParameterValue>(value, key, [&](const YAML::Node& n) { return read_value(in, *method, p, n); });
    axes.push_back(std::move(a));
  }
  // Overrides: a list of {modules: PATTERN, parameter: value, ...}, single values only.
  struct OverrideSpec {
    std::string modules;
    int line;
    std::vector<std::pair<const ParameterInfo*, ParameterValue>> values;
  };
  std::vector<OverrideSpec> override_specs;
  if (overrides_node) {
    if (!overrides_node->IsSequence() || overrides_node->size() == 0) in.fail(*overrides_node, "overrides", "must be a non-empty list of {modules: REGEX, parameter: value}");
    if (!method->apply && !method->linear) in.fail(*overrides_node, "overrides", method->name + " takes no per-module overrides");
    std::set<std::string> override_keys = {"modules"};
    for (const auto& k : allowed)
      if (k != "method" && k != "overrides" && k != "lambda") override_keys.insert(k);
    for (const auto& item : *overrides_node) {
      OverrideSpec spec{"", item.Mark().line + 1, {}};
      for (const auto& [k, v] : in.mapping(item, "overrides[]", override_keys)) {
        if (k == "modules") {
          spec.modules = in.text(v, k);
          Pattern::compile(spec.modules, in.source() + ":" + std::to_string(v.Mark().line + 1), "modules");  // refuses what RE2 cannot match
        } else {
          if (v.IsSequence()) in.fail(v, k, "an override takes one value, not a list (grid axes belong to the entry)");
          const ParameterInfo& p = *find_merge_parameter(k);
          spec.values.emplace_back(&p, read_value(in, *method, p, v));
        }
      }
      if (spec.modules.empty()) in.fail(item, "modules", "is missing: an override names the modules it applies to");
      if (spec.values.empty()) in.fail(item, "overrides[]", "sets no parameter");
      override_specs.push_back(std::move(spec));
    }
  }
  // Registry parameter order, whatever the order of the keys in the file.
  std::vector<std::string> order;
  for (const auto& p : merge_parameters()) order.push_back(p.name);
  std::sort(axes.begin(), axes.end(), [&](const Axis& a, const Axis& b) {
    return std::find(order.begin(), order.end(), a.parameter->name) < std::find(order.begin(), order.end(), b.parameter->name);
  });
  const bool takes_weights = method->takes("weights");
  const bool weighted = std::any_of(weights.begin(), weights.end(), [](double w) { return w != 1.0; });
  if (weighted && !takes_weights) in.fail(keys_node, "method", method->name + " takes no expert weights, but the experts list weights other than 1");

  std::vector<std::size_t> at(axes.size(), 0), sizes;
  for (const auto& a : axes) sizes.push_back(a.values.size());
  while (true) {
    RecipeUnit unit;
    unit.entry = index;
    unit.line = entry.Mark().line + 1;
    unit.method = method->name;
    unit.options.method = *method->method;
    unit.options.lambdas = lambdas;
    if (takes_weights && weighted) unit.options.weights = weights;
    unit.name = method->name;
    for (std::size_t i = 0; i < axes.size(); ++i) {
      apply(unit.options, *axes[i].parameter, axes[i].values[at[i]]);
      unit.name += "-" + axes[i].parameter->flag().substr(2) + "-" + name_piece(value_text(*axes[i].parameter, axes[i].values[at[i]]));
    }
    if (lambda_given && lambdas.size() == 1) unit.name += "-lambda-" + number_text(lambdas.front());
    unit.lambda_subfolders = lambdas.size() > 1;
    std::string problem;
    if (expert_count > 0 && !unit.options.is_valid(expert_count, &problem)) in.fail(entry, "", problem);
    for (const auto& spec : override_specs) {
      RecipeOverride o{spec.modules, spec.line, unit.options, Json::object()};
      for (const auto& [p, v] : spec.values) {
        apply(o.options, *p, v);
        o.parameters[p->name] = p->type == ParameterInfo::Type::kChoice    ? Json(v.choice)
                                : p->type == ParameterInfo::Type::kInteger ? Json(v.integer)
                                                                           : Json(v.number);
      }
      if (expert_count > 0 && !o.options.is_valid(expert_count, &problem))
        throw_error(ErrorCategory::kConfig, in.source() + ":" + std::to_string(spec.line), "override of " + spec.modules + ": " + problem);
      unit.overrides.push_back(std::move(o));
    }
    recipe.units.push_back(std::move(unit));
    if (!next_point(at, sizes)) break;
  }
}

// The recipe in `root`; a manifest's recipe point (`point`) has no output.dir.
Recipe parse_document(const RecipeReader& in, const YAML::Node& root, bool point) {
  const std::string& path = in.source();
  Recipe recipe;
  recipe.source = path;
  std::optional<YAML::Node> merges, experts, output;
  for (const auto& [key, value] : in.mapping(root, "", {"base", "experts", "experts_dir", "interface", "allow_interface_changes", "calibration",
                                                        "output", "merges", "evaluate", "contexts"})) {
    if (key == "evaluate") {
      for (const auto& [k, v] : in.mapping(value, key, {"proxies", "command", "timeout_s"})) {
        if (k == "proxies") recipe.evaluate.proxies = in.boolean(v, k);
        else if (k == "timeout_s") {
          recipe.evaluate.timeout_s = in.number(v, k);
          if (recipe.evaluate.timeout_s <= 0) in.fail(v, k, "must be > 0");
        } else {
          const std::string where = path + ":" + std::to_string(v.Mark().line + 1);
          recipe.evaluate.command = split_command(in.text(v, k), where);
        }
      }
      continue;
    }
    if (key == "base") recipe.base = in.model(value, key);
    else if (key == "experts_dir") recipe.experts_dir = in.path(value, key);
    else if (key == "interface") {
      const std::string spec = in.text(value, key);
      recipe.interface = is_builtin_profile_spec(spec) ? spec : in.path(value, key);
    } else if (key == "allow_interface_changes") recipe.allow_interface_changes = in.boolean(value, key);
    else if (key == "calibration") recipe.calibration = in.path(value, key);
    else if (key == "contexts") recipe.contexts = in.path(value, key);
    else if (key == "experts") experts = value;
    else if (key == "output") output = value;
    else merges = value;
  }
  if (experts.has_value() == !recipe.experts_dir.empty())
    in.fail(root, "experts", "give the experts as a list (experts) or as a folder (experts_dir), exactly one of them");
  std::vector<double> weights;
  if (experts) {
    if (!experts->IsSequence() || experts->size() == 0) in.fail(*experts, "experts", "must be a non-empty list of paths or {name, path, weight}");
    for (const auto& item : *experts) {
      RecipeExpert e;
      e.line = item.Mark().line + 1;
      if (item.IsScalar()) {
        e.path = in.model(item, "experts[]");
      } else {
        for (const auto& [key, value] : in.mapping(item, "experts[]", {"name", "path", "weight"})) {
          if (key == "name") e.name = in.text(value, key);
          else if (key == "path") e.path = in.model(value, key);
          else e.weight = in.number(value, key);
        }
        if (e.path.empty()) in.fail(item, "path", "is missing: every expert needs its folder");
      }
      recipe.experts.push_back(std::move(e));
    }
    const bool any_weight = std::any_of(recipe.experts.begin(), recipe.experts.end(), [](const RecipeExpert& e) { return e.weight.has_value(); });
    if (any_weight)
      for (const auto& e : recipe.experts) weights.push_back(e.weight.value_or(1.0));
  }
  if (!output) in.fail(root, "output", "is missing: the recipe needs output: {dir: FOLDER}");
  bool have_dir = false;
  for (const auto& [key, value] : in.mapping(*output, "output", {"dir", "format", "dtype", "out_rank", "threads"})) {
    if (key == "dir") {
      recipe.output.dir = in.path(value, key);
      have_dir = true;
    } else if (key == "format") {
      const auto f = parse_output_format(in.text(value, key));
      if (!f) in.fail(value, key, "must be checkpoint or adapter");
      recipe.output.format = *f;
    } else if (key == "dtype") {
      const auto d = parse_output_dtype(in.text(value, key));
      if (!d) in.fail(value, key, "must be base, f32, bf16 or f16");
      recipe.output.dtype = *d;
    } else if (key == "out_rank") {
      const std::uint64_t r = in.integer(value, key);
      if (r == 0) in.fail(value, key, "must be at least 1");
      recipe.output.out_rank = static_cast<std::int64_t>(r);
    } else {
      recipe.output.threads = static_cast<unsigned>(in.integer(value, key));
    }
  }
  if (!have_dir && !point) in.fail(*output, "output.dir", "is missing: where the points are written");
  if (!merges || !merges->IsSequence() || merges->size() == 0) in.fail(merges ? *merges : root, "merges", "must be a non-empty list of merge entries");
  const std::size_t expert_count = experts ? recipe.experts.size() : 0;  // experts_dir: known once listed
  for (std::size_t i = 0; i < merges->size(); ++i) expand_entry(in, (*merges)[i], i, weights, expert_count, recipe);

  std::map<std::string, int> names;
  for (const auto& u : recipe.units) {
    const auto [it, fresh] = names.emplace(u.name, u.line);
    if (!fresh)
      throw_error(ErrorCategory::kConfig, path + ":" + std::to_string(u.line),
                  "the merge entry writes " + u.name + ", as the entry at line " + std::to_string(it->second) +
                      " does; give the two entries different parameters");
  }
  return recipe;
}

std::string relative_to(const std::string& path, const std::string& folder) {
  const std::string rel = fs::path(path).lexically_relative(folder).generic_string();
  return rel.empty() ? "." : rel;
}

}  // namespace

std::vector<std::string> RecipeUnit::folders() const {
  if (!lambda_subfolders) return {name};
  std::vector<std::string> out;
  for (const double l : options.lambdas) out.push_back(name + "/" + lambda_folder_name(l));
  return out;
}

Recipe parse_recipe(const std::string& path) {
  const RecipeReader in(path, fs::absolute(path).parent_path());
  YAML::Node root;
  try {
    root = YAML::LoadFile(path);
  } catch (const YAML::BadFile&) {
    throw_error(ErrorCategory::kIo, path, "cannot be read");
  } catch (const YAML::ParserException& e) {
    in.fail(e.mark, "", "is not valid YAML: " + e.msg);
  }
  return parse_document(in, root, false);
}

Recipe parse_recipe_document(const Json& document, const std::string& source, const std::string& folder) {
  const RecipeReader in(source, fs::absolute(folder).lexically_normal());
  YAML::Node root;
  try {
    root = YAML::Load(document.dump(2));  // JSON is YAML's flow style
  } catch (const YAML::ParserException& e) {
    in.fail(e.mark, "", "is not valid YAML: " + e.msg);
  }
  return parse_document(in, root, false);
}

Recipe parse_recipe_point(const Json& point, const std::string& manifest_path, const std::string& output_folder) {
  if (!point.is_object()) throw_error(ErrorCategory::kConfig, manifest_path, "records no recipe point (written by an earlier pwmerge, or a routed merge)");
  const RecipeReader in(manifest_path + " (recipe)", fs::absolute(output_folder).lexically_normal());
  YAML::Node root;
  try {
    root = YAML::Load(point.dump());  // JSON is YAML's flow style
  } catch (const YAML::ParserException& e) {
    in.fail(e.mark, "", "is not valid YAML: " + e.msg);
  }
  Recipe recipe = parse_document(in, root, true);
  if (recipe.units.size() != 1) throw_error(ErrorCategory::kConfig, manifest_path, "its recipe point must be exactly one merge at one lambda");
  return recipe;
}

Json RecipePoint::to_json(const std::string& folder) const {
  Json j = Json::object();
  if (!base.empty()) j["base"] = relative_to(base, folder);
  Json list = Json::array();
  for (std::size_t i = 0; i < experts.size(); ++i) {
    Json e = {{"name", experts[i].first}, {"path", relative_to(experts[i].second, folder)}};
    if (!options.weights.empty()) e["weight"] = options.weights[i];
    list.push_back(std::move(e));
  }
  j["experts"] = list;
  j["interface"] = is_builtin_profile_spec(interface) ? interface : relative_to(interface, folder);
  if (allow_interface_changes) j["allow_interface_changes"] = true;
  if (!calibration.empty()) j["calibration"] = relative_to(calibration, folder);
  j["output"] = {{"format", output_format_name(format)}, {"dtype", output_dtype_name(dtype)}};
  if (out_rank) j["output"]["out_rank"] = *out_rank;
  const MethodInfo& method = method_info(options.method);
  Json merge = {{"method", method.name}};
  for (const auto& p : merge_parameters()) {
    if (!method.takes(p.name) || p.name == "lambda" || p.name == "weights") continue;
    if (p.name == "space") merge["space"] = space_name(*options.space);
    else if (p.type == ParameterInfo::Type::kChoice) merge[p.name] = *choice_text(options, p.name);
    else if (p.type == ParameterInfo::Type::kInteger) merge[p.name] = *options.seed;
    else merge[p.name] = *(options.*numeric_option(p.name));
  }
  if (!overrides.empty()) merge["overrides"] = overrides;
  PWM_ASSERT(options.lambdas.size() == 1);
  merge["lambda"] = options.lambdas.front();
  j["merges"] = Json::array({merge});
  return j;
}

std::vector<std::string> split_command(const std::string& text, const std::string& source) {
  std::vector<std::string> words;
  std::string word;
  bool in_word = false;
  char quote = 0;
  for (std::size_t i = 0; i < text.size(); ++i) {
    const char c = text[i];
    if (quote == '\'') {
      if (c == '\'') quote = 0;
      else word += c;
    } else if (quote == '"') {
      if (c == '"') quote = 0;
      else if (c == '\\' && i + 1 < text.size() && std::string_view("\"\\$`").find(text[i + 1]) != std::string_view::npos) word += text[++i];
      else word += c;
    } else if (c == '\'' || c == '"') {
      quote = c;
      in_word = true;
    } else if (c == '\\') {
      if (i + 1 < text.size()) word += text[++i];
      in_word = true;
    } else if (c == ' ' || c == '\t' || c == '\n') {
      if (in_word) words.push_back(std::move(word));
      word.clear();
      in_word = false;
    } else {
      word += c;
      in_word = true;
    }
  }
  if (quote) throw_error(ErrorCategory::kConfig, source, std::string("key 'command': an unclosed ") + quote + " quote");
  if (in_word) words.push_back(std::move(word));
  if (words.empty()) throw_error(ErrorCategory::kConfig, source, "key 'command': is empty");
  return words;
}

std::pair<std::size_t, std::size_t> parse_shard(const std::string& text) {
  const auto slash = text.find('/');
  std::size_t i = 0, n = 0;
  const char* end = text.data() + text.size();
  const bool ok = slash != std::string::npos &&
                  std::from_chars(text.data(), text.data() + slash, i).ptr == text.data() + slash &&
                  std::from_chars(text.data() + slash + 1, end, n).ptr == end && slash > 0 && slash + 1 < text.size() && n >= 1 && i < n;
  if (!ok) throw_error(ErrorCategory::kUsage, "", "--shard " + text + ": must be I/N with 0 <= I < N (a job array's index and count)");
  return {i, n};
}

}  // namespace pwmerge
