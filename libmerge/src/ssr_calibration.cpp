// SSR-Merge calibration data: raw inputs streamed into statistics, statistics files read back
// and checked against the bank, and written.
#include <pwmerge/ssr.h>

#include <pwmerge/cancel.h>
#include <pwmerge/error.h>
#include <pwmerge/formats/sha256.h>

#include "gemm.h"
#include "ssr_blocks.h"
#include "thread_pool.h"

#include <atomic>
#include <filesystem>
#include <future>
#include <set>
#include <thread>

namespace pwmerge {
namespace {
namespace fs = std::filesystem;

struct RawSource {
  const CalibrationFile* file;
  const RawCalibrationTensor* tensor;
  std::size_t block;  // position of the tensor's expert among the module's entries
};

std::vector<std::string> expert_digests(const ExpertBank& bank) {
  std::vector<std::string> out;
  for (const auto& e : bank.experts()) out.push_back(sha256_file(e.weights().path()));
  return out;
}

unsigned worker_count(unsigned threads) { return threads ? threads : std::max(1u, std::thread::hardware_concurrency()); }

// Streams every source of one module through an accumulator, chunk by chunk, in source order.
SsrModuleStats accumulate_module(const ExpertBank& bank, const BankModule& module, const std::vector<RawSource>& sources) {
  LowRankUpdate stacked = weighted_factor_sum(bank, module, std::vector<double>(bank.size(), 1.0));
  SsrAccumulator accumulator(std::move(stacked.a), detail::block_ranks(module));
  const auto width = static_cast<Eigen::Index>(module.cols);
  const std::uint64_t chunk_rows = std::max<std::uint64_t>(1, kSsrChunkBytes / (sizeof(double) * module.cols));
  RowMatrixXd chunk;
  for (const RawSource& s : sources) {
    for (std::uint64_t first = 0; first < s.tensor->rows(); first += chunk_rows) {
      throw_if_cancelled();
      const std::uint64_t count = std::min(chunk_rows, s.tensor->rows() - first);
      chunk.resize(static_cast<Eigen::Index>(count), width);
      s.file->read_rows(*s.tensor, first, std::span<double>(chunk.data(), static_cast<std::size_t>(chunk.size())));
      accumulator.add(s.block, chunk);
    }
  }
  return accumulator.stats();
}

const BankModule& module_named(const ExpertBank& bank, const std::string& name) {
  for (const auto& m : bank.modules())
    if (m.module == name) return m;
  PWM_ASSERT(false);  // the schema only admits the bank's modules
  return bank.modules().front();
}

[[noreturn]] void binding_error(const std::string& path, const std::string& detail) {
  throw_error(ErrorCategory::kUsage, path, "statistics belong to another bank: " + detail + " (re-run `pwmerge calib reduce` for this bank)");
}

}  // namespace

CalibrationSchema calibration_schema(const ExpertBank& bank) {
  CalibrationSchema schema;
  for (const auto& m : bank.modules()) schema.module_widths[m.module] = m.fan_in_fan_out ? m.rows : m.cols;
  for (const auto& e : bank.experts()) schema.experts.push_back(e.name());
  return schema;
}

SsrStatistics reduce_calibration(const ExpertBank& bank, const std::vector<std::string>& raw_files, unsigned threads,
                                 const SsrProgress& progress) {
  const CalibrationSchema schema = calibration_schema(bank);
  std::vector<CalibrationFile> files;
  // Rows of several files add up, so a file given twice would count its tokens twice.
  std::set<std::string> seen;
  for (const auto& path : raw_files) {
    std::error_code ec;
    if (!seen.insert(fs::weakly_canonical(path, ec).string()).second)
      throw_error(ErrorCategory::kUsage, path, "raw calibration file listed twice (its tokens would count twice)");
    files.push_back(CalibrationFile::open(path, schema));
    if (files.back().kind() != CalibrationKind::kRaw)
      throw_error(ErrorCategory::kUsage, path, "holds statistics (ssr.*), not raw inputs (calib.*): it is already reduced");
  }
  // Sources per module in file, then tensor order: the accumulation order, fixed for an input.
  std::map<std::string, std::vector<RawSource>> sources;
  for (const auto& file : files) {
    for (const auto& t : file.raw()) {
      const BankModule& module = module_named(bank, t.module);
      std::size_t block = module.entries.size();
      for (std::size_t i = 0; i < module.entries.size(); ++i)
        if (module.entries[i].expert == t.expert) block = i;
      if (block == module.entries.size())
        throw_tensor_error(ErrorCategory::kUsage, file.path(), t.tensor->name,
                           "expert " + schema.experts[t.expert] + " does not adapt " + t.module + ": its inputs there have no target");
      if (module.fan_in_fan_out)
        throw_tensor_error(ErrorCategory::kUnsupported, file.path(), t.tensor->name, "SSR of fan_in_fan_out modules is not supported");
      if (module.entries.size() < 2) continue;  // one expert passes through: nothing to estimate
      sources[t.module].push_back({&file, &t, block});
    }
  }
  // Every expert of a module with data must have tokens there, or its update would be dropped.
  for (const auto& [name, list] : sources) {
    const BankModule& module = module_named(bank, name);
    for (std::size_t i = 0; i < module.entries.size(); ++i) {
      const bool has_tokens = std::any_of(list.begin(), list.end(), [&](const RawSource& s) { return s.block == i; });
      if (!has_tokens)
        throw_tensor_error(ErrorCategory::kUsage, "", std::string(kCalibRawPrefix) + name + "." + schema.experts[module.entries[i].expert],
                           "zero tokens: the raw files hold inputs of " + name + " for other experts but none for expert " +
                               schema.experts[module.entries[i].expert] + " (SSR would drop its update there)");
    }
  }

  SsrStatistics stats;
  stats.experts = schema.experts;
  stats.expert_sha256 = expert_digests(bank);
  detail::use_single_threaded_blas();
  // On an error or an interrupt (thrown by `progress`) the queued modules are skipped, so the
  // pool's destructor does not first finish the whole reduction. Declared before the pool: the
  // workers read it until the pool is destroyed.
  std::atomic<bool> cancelled{false};
  detail::ThreadPool pool(worker_count(threads));
  std::vector<std::pair<std::string, std::future<SsrModuleStats>>> jobs;
  for (const auto& [name, list] : sources) {
    const BankModule* module = &module_named(bank, name);
    const std::vector<RawSource>* l = &list;
    jobs.emplace_back(name, pool.submit([&bank, &cancelled, module, l] {
                        return cancelled ? SsrModuleStats{} : accumulate_module(bank, *module, *l);
                      }));
  }
  try {
    for (std::size_t i = 0; i < jobs.size(); ++i) {
      stats.modules.emplace(jobs[i].first, jobs[i].second.get());
      if (progress) progress(i + 1, jobs.size());
    }
  } catch (...) {
    cancelled = true;
    throw;
  }
  return stats;
}

SsrStatistics load_calibration(const ExpertBank& bank, const std::string& path, unsigned threads, CalibrationKind* kind,
                               const SsrProgress& progress) {
  const CalibrationFile file = CalibrationFile::open(path, calibration_schema(bank));
  if (kind) *kind = file.kind();
  if (file.kind() == CalibrationKind::kRaw) return reduce_calibration(bank, {path}, threads, progress);

  const CalibrationBinding& b = file.binding();
  SsrStatistics stats;
  stats.experts = calibration_schema(bank).experts;
  stats.expert_sha256 = expert_digests(bank);
  for (std::size_t i = 0; i < std::max(b.experts.size(), stats.experts.size()); ++i) {
    const std::string theirs = i < b.experts.size() ? b.experts[i] : "(none)";
    const std::string ours = i < stats.experts.size() ? stats.experts[i] : "(none)";
    if (theirs != ours)
      binding_error(path, "expert " + std::to_string(i + 1) + " is '" + theirs + "' in the statistics but '" + ours + "' in the bank");
    if (b.expert_sha256[i] != stats.expert_sha256[i])
      binding_error(path, "expert '" + ours + "': adapter_model.safetensors has sha256 " + stats.expert_sha256[i] + ", the statistics were reduced for " +
                              b.expert_sha256[i]);
  }
  for (const auto& m : file.stats()) {
    const BankModule& module = module_named(bank, m.module);
    if (module.entries.size() < 2 || module.fan_in_fan_out)
      throw_tensor_error(ErrorCategory::kUsage, path, m.g->name, "module " + m.module + " is not merged by SSR (one expert, or fan_in_fan_out)");
    if (m.rank != module.total_rank())
      binding_error(path, "module " + m.module + " has rank " + std::to_string(m.rank) + " in the statistics but " +
                              std::to_string(module.total_rank()) + " in the bank");
    const auto r = static_cast<Eigen::Index>(m.rank);
    SsrModuleStats s;
    s.g = Eigen::Map<const RowMatrixXd>(file.read_square(*m.g, m.rank).data(), r, r);
    s.q = Eigen::Map<const RowMatrixXd>(file.read_square(*m.q, m.rank).data(), r, r);
    s.tokens = file.read_count(*m.n);
    stats.modules.emplace(m.module, std::move(s));
  }
  return stats;
}

void write_ssr_statistics(const SsrStatistics& stats, const std::string& path, bool force) {
  // Row-major copies (the file's layout; Eigen's default is column-major): R <= a few hundred.
  std::vector<std::pair<RowMatrixXd, RowMatrixXd>> row_major;
  row_major.reserve(stats.modules.size());
  std::vector<CalibrationStatsModule> modules;
  for (const auto& [module, s] : stats.modules) {
    const auto& [g, q] = row_major.emplace_back(s.g, s.q);
    const auto r = static_cast<std::uint64_t>(g.rows());
    modules.push_back({module, r, {g.data(), static_cast<std::size_t>(g.size())}, {q.data(), static_cast<std::size_t>(q.size())}, s.tokens});
  }
  write_calibration_stats(stats.experts, stats.expert_sha256, modules, path, force);
}

}  // namespace pwmerge
