#include <pwmerge/formats/calibration.h>

#include <pwmerge/error.h>
#include <pwmerge/formats/json.h>
#include <pwmerge/formats/output.h>
#include <pwmerge/formats/safetensors_writer.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <map>
#include <set>

namespace pwmerge {
namespace {

bool starts_with(std::string_view s, std::string_view prefix) { return s.substr(0, prefix.size()) == prefix; }

// The (module, expert) a raw name spells; exactly one pair of the schema must match, because
// both parts may contain dots ("calib.a.b.c" could be module "a.b" + expert "c" or "a" + "b.c").
RawCalibrationTensor resolve_raw(const TensorInfo& t, const CalibrationSchema& schema, const std::string& path) {
  const std::string_view rest = std::string_view(t.name).substr(kCalibRawPrefix.size());
  std::vector<RawCalibrationTensor> matches;
  for (const auto& [module, width] : schema.module_widths) {
    if (rest.size() <= module.size() + 1 || !starts_with(rest, module) || rest[module.size()] != '.') continue;
    const std::string_view expert = rest.substr(module.size() + 1);
    for (std::size_t e = 0; e < schema.experts.size(); ++e)
      if (schema.experts[e] == expert) matches.push_back({module, e, &t});
  }
  if (matches.empty())
    throw_tensor_error(ErrorCategory::kFormat, path, t.name,
                       "unexpected tensor name: expected calib.<module>.<expert> with an adapted module and an expert of the bank");
  if (matches.size() > 1)
    throw_tensor_error(ErrorCategory::kFormat, path, t.name,
                       "ambiguous name: module '" + matches[0].module + "' + expert '" + schema.experts[matches[0].expert] +
                           "' and module '" + matches[1].module + "' + expert '" + schema.experts[matches[1].expert] + "' both spell it");
  const RawCalibrationTensor& r = matches.front();
  if (!is_floating(t.dtype))
    throw_tensor_error(ErrorCategory::kDtype, path, t.name, "dtype " + std::string(dtype_name(t.dtype)) + ", expected F32, F16, BF16 or F64");
  const std::uint64_t width = schema.module_widths.at(r.module);
  if (t.shape.size() != 2 || t.shape[1] != width)
    throw_tensor_error(ErrorCategory::kShape, path, t.name,
                       "shape " + shape_to_string(t.shape) + ", expected [tokens, " + std::to_string(width) + "] (the input width of " +
                           r.module + ")");
  if (t.shape[0] == 0)
    throw_tensor_error(ErrorCategory::kShape, path, t.name, "zero tokens: a recorded expert must contribute at least one row");
  return r;
}

std::vector<std::string> string_list(const InputJson& j, const std::string& path, const std::string& key) {
  if (!j.is_array()) throw_error(ErrorCategory::kFormat, path, "__metadata__ " + key + ": expected a JSON array of strings");
  std::vector<std::string> out;
  for (const auto& v : j) out.push_back(json_string(v, path, "__metadata__ " + key));
  return out;
}

CalibrationBinding parse_binding(const std::map<std::string, std::string>& meta, const std::string& path) {
  auto get = [&](std::string_view key) -> InputJson {
    const auto it = meta.find(std::string(key));
    if (it == meta.end())
      throw_error(ErrorCategory::kFormat, path, "statistics file without __metadata__ " + std::string(key) + " (write it with `pwmerge calib reduce`)");
    return parse_json_strict(it->second, path + " __metadata__ " + std::string(key));
  };
  CalibrationBinding b;
  b.experts = string_list(get(kCalibExpertsKey), path, std::string(kCalibExpertsKey));
  b.expert_sha256 = string_list(get(kCalibDigestsKey), path, std::string(kCalibDigestsKey));
  if (b.expert_sha256.size() != b.experts.size())
    throw_error(ErrorCategory::kFormat, path,
                "__metadata__ lists " + std::to_string(b.experts.size()) + " experts but " + std::to_string(b.expert_sha256.size()) + " digests");
  const InputJson ranks = get(kCalibRanksKey);
  if (!ranks.is_object()) throw_error(ErrorCategory::kFormat, path, "__metadata__ " + std::string(kCalibRanksKey) + ": expected a JSON object");
  for (const auto& [module, r] : ranks.items()) {
    b.ranks[module] = json_uint(r, path, "__metadata__ " + std::string(kCalibRanksKey) + "." + module);
    if (b.ranks[module] == 0) throw_error(ErrorCategory::kFormat, path, "__metadata__ rank of " + module + " is 0");
  }
  return b;
}

void parse_stats(const SafetensorsFile& file, const CalibrationSchema& schema, CalibrationBinding* binding,
                 std::vector<StatsCalibrationModule>* stats) {
  const std::string& path = file.path();
  *binding = parse_binding(file.metadata(), path);
  std::map<std::string, StatsCalibrationModule> by_module;
  for (const auto& t : file.tensors()) {
    const std::string_view rest = std::string_view(t.name).substr(kCalibStatsPrefix.size());
    const auto dot = rest.rfind('.');
    const std::string module(rest.substr(0, dot == std::string_view::npos ? 0 : dot));
    const std::string_view part = dot == std::string_view::npos ? std::string_view() : rest.substr(dot + 1);
    if (!schema.module_widths.count(module) || (part != "G" && part != "Q" && part != "N"))
      throw_tensor_error(ErrorCategory::kFormat, path, t.name, "unexpected tensor name: expected ssr.<adapted module>.{G,Q,N}");
    const auto rank = binding->ranks.find(module);
    if (rank == binding->ranks.end())
      throw_tensor_error(ErrorCategory::kFormat, path, t.name, "module has no rank in __metadata__ " + std::string(kCalibRanksKey));
    auto& m = by_module[module];
    m.module = module;
    m.rank = rank->second;
    if (part == "N") {
      if (t.dtype != Dtype::kI64 || !(t.shape.empty() || t.shape == Shape{1}))
        throw_tensor_error(ErrorCategory::kShape, path, t.name,
                           std::string(dtype_name(t.dtype)) + " " + shape_to_string(t.shape) + ", expected an I64 token count of shape [] or [1]");
      m.n = &t;
    } else {
      if (t.dtype != Dtype::kF64) throw_tensor_error(ErrorCategory::kDtype, path, t.name, "dtype " + std::string(dtype_name(t.dtype)) + ", expected F64");
      if (t.shape != Shape{m.rank, m.rank})
        throw_tensor_error(ErrorCategory::kShape, path, t.name,
                           "shape " + shape_to_string(t.shape) + ", expected [" + std::to_string(m.rank) + ", " + std::to_string(m.rank) + "]");
      (part == "G" ? m.g : m.q) = &t;
    }
  }
  for (auto& [module, m] : by_module) {
    if (!m.g || !m.q || !m.n)
      throw_error(ErrorCategory::kFormat, path, "module " + module + " lacks one of ssr." + module + ".{G,Q,N}");
    stats->push_back(m);
  }
  for (const auto& [module, r] : binding->ranks)
    if (!by_module.count(module)) throw_error(ErrorCategory::kFormat, path, "__metadata__ ranks name module " + module + ", which has no statistics");
}

}  // namespace

const char* calibration_kind_name(CalibrationKind kind) { return kind == CalibrationKind::kRaw ? "raw" : "stats"; }

CalibrationFile CalibrationFile::open(const std::string& path, const CalibrationSchema& schema) {
  CalibrationFile out(SafetensorsFile::open(path));
  const SafetensorsFile& file = out.file_;
  std::size_t raw = 0, stats = 0;
  for (const auto& t : file.tensors()) {
    if (starts_with(t.name, kCalibRawPrefix)) ++raw;
    else if (starts_with(t.name, kCalibStatsPrefix)) ++stats;
    else throw_tensor_error(ErrorCategory::kFormat, path, t.name, "unexpected tensor name: expected calib.<module>.<expert> or ssr.<module>.{G,Q,N}");
  }
  if (raw == 0 && stats == 0) throw_error(ErrorCategory::kFormat, path, "holds no calibration tensor");
  if (raw != 0 && stats != 0) throw_error(ErrorCategory::kFormat, path, "mixes raw inputs (calib.*) and statistics (ssr.*)");
  out.kind_ = raw != 0 ? CalibrationKind::kRaw : CalibrationKind::kStats;
  const auto kind = file.metadata().find(std::string(kCalibKindKey));
  const std::string_view expected = out.kind_ == CalibrationKind::kRaw ? kCalibKindRaw : kCalibKindStats;
  if (out.kind_ == CalibrationKind::kStats && kind == file.metadata().end())
    throw_error(ErrorCategory::kFormat, path, "statistics file without __metadata__ " + std::string(kCalibKindKey));
  if (kind != file.metadata().end() && kind->second != expected)
    throw_error(ErrorCategory::kFormat, path,
                "__metadata__ " + std::string(kCalibKindKey) + " = '" + kind->second + "' but the tensors are " + std::string(expected));
  if (out.kind_ == CalibrationKind::kRaw) {
    for (const auto& t : file.tensors()) out.raw_.push_back(resolve_raw(t, schema, path));
  } else {
    parse_stats(file, schema, &out.binding_, &out.stats_);
  }
  return out;
}

void CalibrationFile::read_rows(const RawCalibrationTensor& t, std::uint64_t first, std::span<double> out) const {
  const std::uint64_t width = t.width();
  PWM_ASSERT(width > 0 && out.size() % width == 0);
  const std::uint64_t count = out.size() / width;
  PWM_ASSERT(first + count <= t.rows());
  const std::size_t element = dtype_bits(t.tensor->dtype) / 8;
  std::vector<std::byte> bytes(out.size() * element);
  file_.read_into(*t.tensor, bytes, first * width * element);
  decode_to_double(t.tensor->dtype, bytes, out);
  for (std::size_t i = 0; i < out.size(); ++i)
    if (!std::isfinite(out[i]))
      throw_tensor_error(ErrorCategory::kNumeric, path(), t.tensor->name,
                         "non-finite value at row " + std::to_string(first + i / width) + ", column " + std::to_string(i % width));
}

std::vector<double> CalibrationFile::read_square(const TensorInfo& tensor, std::uint64_t rank) const {
  PWM_ASSERT(tensor.dtype == Dtype::kF64 && tensor.numel() == rank * rank);
  std::vector<double> out(static_cast<std::size_t>(rank * rank));
  decode_to_double(Dtype::kF64, file_.data(tensor), out);
  for (std::size_t i = 0; i < out.size(); ++i)
    if (!std::isfinite(out[i]))
      throw_tensor_error(ErrorCategory::kNumeric, path(), tensor.name,
                         "non-finite value at row " + std::to_string(i / rank) + ", column " + std::to_string(i % rank));
  return out;
}

std::uint64_t CalibrationFile::read_count(const TensorInfo& tensor) const {
  PWM_ASSERT(tensor.dtype == Dtype::kI64 && tensor.numel() == 1);
  std::int64_t n = 0;
  std::memcpy(&n, file_.data(tensor).data(), 8);  // little-endian, as the format is
  if (n <= 0) throw_tensor_error(ErrorCategory::kShape, path(), tensor.name, "zero tokens (N = " + std::to_string(n) + "), expected N >= 1");
  return static_cast<std::uint64_t>(n);
}

}  // namespace pwmerge

namespace pwmerge {

void write_calibration_stats(const std::vector<std::string>& experts, const std::vector<std::string>& expert_sha256,
                             const std::vector<CalibrationStatsModule>& modules, const std::string& path, bool force) {
  namespace fs = std::filesystem;
  std::error_code ec;
  if (!force && fs::exists(fs::symlink_status(path, ec))) throw_error(ErrorCategory::kUsage, path, "destination exists; pass --force to replace it");
  if (modules.empty())
    throw_error(ErrorCategory::kUsage, path, "no module adapted by two or more experts has calibration inputs: nothing to write");
  Json ranks = Json::object();
  std::map<std::string, const CalibrationStatsModule*, std::less<>> by_name;
  std::vector<TensorPlan> plans;
  for (const auto& m : modules) {
    PWM_ASSERT(m.g.size() == m.rank * m.rank && m.q.size() == m.rank * m.rank);
    ranks[m.module] = m.rank;
    by_name[m.module] = &m;
    const std::string prefix = std::string(kCalibStatsPrefix) + m.module;
    plans.push_back({prefix + ".G", Dtype::kF64, {m.rank, m.rank}});
    plans.push_back({prefix + ".Q", Dtype::kF64, {m.rank, m.rank}});
    plans.push_back({prefix + ".N", Dtype::kI64, {}});
  }
  const std::map<std::string, std::string> metadata = {{"format", "pt"},
                                                       {std::string(kCalibKindKey), std::string(kCalibKindStats)},
                                                       {std::string(kCalibExpertsKey), Json(experts).dump()},
                                                       {std::string(kCalibDigestsKey), Json(expert_sha256).dump()},
                                                       {std::string(kCalibRanksKey), ranks.dump()}};
  const std::string staged = staging_path_for(path);
  fs::remove(staged, ec);
  {
    SafetensorsWriter writer(staged, reference_order(plans), metadata);
    for (const auto& plan : writer.tensors()) {
      const std::string_view name = plan.name;
      const auto dot = name.rfind('.');
      const auto found = by_name.find(name.substr(kCalibStatsPrefix.size(), dot - kCalibStatsPrefix.size()));
      PWM_ASSERT(found != by_name.end());
      const CalibrationStatsModule& m = *found->second;
      const std::string_view which = name.substr(dot + 1);
      std::vector<std::byte> bytes(plan.byte_size());
      if (which == "N") {
        const auto n = static_cast<std::int64_t>(m.tokens);
        std::memcpy(bytes.data(), &n, sizeof n);
      } else {
        std::memcpy(bytes.data(), (which == "G" ? m.g : m.q).data(), bytes.size());
      }
      writer.write_tensor(plan.name, bytes);
    }
    writer.finish();
  }
  rename_into_place(staged, path, force);
}

}  // namespace pwmerge
