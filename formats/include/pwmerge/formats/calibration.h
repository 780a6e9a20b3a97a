// pwmerge/formats/calibration.h — calibration files for SSR-Merge: raw layer inputs or reduced
// statistics, in one safetensors file.
//
// Raw inputs (what a runtime records, see examples/record_calibration.py):
//   calib.<module>.<expert>   [N, d_in]  F32, F16, BF16 or F64, one row per token: the inputs
//                             of the linear layer <module> (base module name, e.g.
//                             action_head.model.transformer_blocks.0.attn1.to_k) while the
//                             policy ran with expert <expert> (its name, PeftAdapter::name()).
//   __metadata__ optional; "pwmerge.kind", when present, is "ssr-raw".
//   The same (module, expert) may appear in several files: their rows add up.
// Reduced statistics (what `pwmerge calib reduce` writes with write_calibration_stats), per
// module adapted by >= 2 experts:
//   ssr.<module>.G   F64 [R, R]      sum over all tokens of z z^T, z = A_c x
//   ssr.<module>.Q   F64 [R, R]      block row k: sum over expert k's tokens of (A_k x) z^T
//   ssr.<module>.N   I64 [] or [1]   the number of tokens, >= 1
//   __metadata__ (all required) binds the file to one bank in one order:
//     "pwmerge.kind"          "ssr-stats"
//     "pwmerge.experts"       JSON array of the expert names, in bank order
//     "pwmerge.expert_sha256" JSON array of the sha256 of each expert's adapter_model.safetensors
//     "pwmerge.ranks"         JSON object module -> R (the sum of the ranks that adapt it)
//
// Module and expert names both contain dots, so a raw name is resolved against the lists the
// caller gives (formats knows nothing about banks): exactly one (module, expert) of the schema
// must spell it.
//
// Contract
//  * open() validates the whole header before any value is read: every tensor name resolves
//    (an unknown or ambiguous name is kFormat naming it), raw and statistics tensors never mix,
//    raw tensors are 2-D floating with width == the module's d_in (kShape) and at least one row
//    ("zero tokens", kShape); statistics have their metadata, all three tensors per module, the
//    dtypes and the shapes [R, R] of pwmerge.ranks. A file with no calibration tensor is kFormat.
//  * read_rows() decodes rows of a raw tensor to double through SafetensorsFile::read_into (no
//    page of the mapping stays resident), and refuses NaN/Inf naming the tensor and the row.
//  * Whether statistics belong to a bank (names, order, digests, ranks) is checked by the
//    caller, which knows the bank (pwmerge/ssr.h).
#pragma once

#include <pwmerge/formats/safetensors.h>

#include <cstdint>
#include <map>
#include <span>
#include <string>
#include <vector>

namespace pwmerge {

inline constexpr std::string_view kCalibRawPrefix = "calib.";
inline constexpr std::string_view kCalibStatsPrefix = "ssr.";
inline constexpr std::string_view kCalibKindKey = "pwmerge.kind";
inline constexpr std::string_view kCalibExpertsKey = "pwmerge.experts";
inline constexpr std::string_view kCalibDigestsKey = "pwmerge.expert_sha256";
inline constexpr std::string_view kCalibRanksKey = "pwmerge.ranks";
inline constexpr std::string_view kCalibKindRaw = "ssr-raw";
inline constexpr std::string_view kCalibKindStats = "ssr-stats";

// What names may appear: the modules (with their input width d_in) and the experts.
struct CalibrationSchema {
  std::map<std::string, std::uint64_t> module_widths;
  std::vector<std::string> experts;
};

enum class CalibrationKind { kRaw, kStats };
const char* calibration_kind_name(CalibrationKind kind);  // "raw" | "stats"

struct RawCalibrationTensor {
  std::string module;
  std::size_t expert = 0;  // index into CalibrationSchema::experts
  const TensorInfo* tensor = nullptr;
  std::uint64_t rows() const { return tensor->shape[0]; }
  std::uint64_t width() const { return tensor->shape[1]; }
};

struct StatsCalibrationModule {
  std::string module;
  std::uint64_t rank = 0;  // R
  const TensorInfo* g = nullptr;
  const TensorInfo* q = nullptr;
  const TensorInfo* n = nullptr;
};

// The __metadata__ binding of a statistics file.
struct CalibrationBinding {
  std::vector<std::string> experts;
  std::vector<std::string> expert_sha256;
  std::map<std::string, std::uint64_t> ranks;
};

// One module's reduced statistics, viewed in the caller's memory (R*R doubles each, row-major).
struct CalibrationStatsModule {
  std::string module;
  std::uint64_t rank = 0;
  std::span<const double> g, q;
  std::uint64_t tokens = 0;
};

// Writes a statistics file: the three tensors of every module (the reference writer's order),
// __metadata__ binding it to the experts and their digests (and the modules' ranks), into
// a hidden sibling that is fsynced and renamed into place. kUsage when `path` exists and not
// `force`, or when there is no module to write.
void write_calibration_stats(const std::vector<std::string>& experts, const std::vector<std::string>& expert_sha256,
                             const std::vector<CalibrationStatsModule>& modules, const std::string& path, bool force);

class CalibrationFile {
 public:
  static CalibrationFile open(const std::string& path, const CalibrationSchema& schema);
  // Move-only: the entries point into the file's tensor list.
  CalibrationFile(CalibrationFile&&) = default;
  CalibrationFile& operator=(CalibrationFile&&) = default;
  CalibrationFile(const CalibrationFile&) = delete;
  CalibrationFile& operator=(const CalibrationFile&) = delete;

  CalibrationKind kind() const { return kind_; }
  const std::string& path() const { return file_.path(); }
  const SafetensorsFile& file() const { return file_; }
  const std::vector<RawCalibrationTensor>& raw() const { return raw_; }          // file order
  const std::vector<StatsCalibrationModule>& stats() const { return stats_; }  // module order
  const CalibrationBinding& binding() const { return binding_; }               // statistics only

  // Rows [first, first + out.size() / width) of a raw tensor, row-major, as doubles.
  void read_rows(const RawCalibrationTensor& tensor, std::uint64_t first, std::span<double> out) const;
  // G or Q of a statistics module: R*R doubles, row-major, finite (kNumeric otherwise).
  std::vector<double> read_square(const TensorInfo& tensor, std::uint64_t rank) const;
  // N of a statistics module: >= 1 (kShape "zero tokens" otherwise).
  std::uint64_t read_count(const TensorInfo& tensor) const;

 private:
  explicit CalibrationFile(SafetensorsFile file) : file_(std::move(file)) {}
  SafetensorsFile file_;
  CalibrationKind kind_ = CalibrationKind::kRaw;
  std::vector<RawCalibrationTensor> raw_;
  std::vector<StatsCalibrationModule> stats_;
  CalibrationBinding binding_;
};

}  // namespace pwmerge
