#include <pwmerge/bank.h>

#include "finite.h"

#include <pwmerge/error.h>
#include <pwmerge/formats/hf_cache.h>

#include <algorithm>
#include <bit>
#include <cmath>
#include <filesystem>
#include <map>
#include <memory>

namespace pwmerge {
namespace fs = std::filesystem;
namespace {

using RowMajor = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

using detail::all_finite;

void read_factor_into(const SafetensorsFile& file, const TensorInfo& t, std::span<double> flat) {
  PWM_ASSERT(flat.size() == t.numel());
  // pread into a buffer rather than faulting the mapping in page by page (costly in a VM).
  const auto size = static_cast<std::size_t>(t.byte_size());
  const std::unique_ptr<std::byte[]> bytes(new std::byte[size]);  // not zero-filled: read over whole
  file.read_into(t, std::span<std::byte>(bytes.get(), size));
  decode_to_double(t.dtype, std::span<const std::byte>(bytes.get(), size), flat);
  if (!all_finite(flat))
    for (std::size_t i = 0; i < flat.size(); ++i)
      if (!std::isfinite(flat[i]))
        throw Error(ErrorCategory::kNumeric, file.path(), t.name, Error::kNoOffset,
                    "element " + std::to_string(i) + " is " + std::to_string(flat[i]) + "; LoRA factors must be finite");
}

RowMajor read_factor(const SafetensorsFile& file, const TensorInfo& t) {
  RowMajor values(static_cast<Eigen::Index>(t.shape[0]), static_cast<Eigen::Index>(t.shape[1]));
  read_factor_into(file, t, std::span<double>(values.data(), static_cast<std::size_t>(values.size())));
  return values;
}

}  // namespace

std::uint64_t BankModule::total_rank() const {
  std::uint64_t r = 0;
  for (const auto& e : entries) r += e.lora->rank();
  return r;
}

ExpertSource parse_expert_argument(const std::string& argument) {
  std::error_code ec;
  const auto eq = argument.find('=');
  if (eq != std::string::npos && !fs::exists(argument, ec)) {
    const std::string name = argument.substr(0, eq);
    if (!is_safe_expert_name(name))
      throw_error(ErrorCategory::kUsage, argument,
                  "expert name '" + name + "' is not safe in file and tensor names (a letter or digit, then letters, digits, '.', '_' or '-')");
    return {name, resolve_model_path(argument.substr(eq + 1))};
  }
  const std::string folder = resolve_model_path(argument);
  if (folder != argument) {  // a Hub id: named after the repository
    const std::string repo = parse_hub_id(argument)->repo;
    return {repo.substr(repo.find('/') + 1), folder};
  }
  return {"", folder};
}

std::vector<ExpertSource> list_expert_folders(const std::string& folder) {
  std::error_code ec;
  if (!fs::is_directory(folder, ec)) throw_error(ErrorCategory::kIo, folder, "is not a folder of experts");
  std::vector<ExpertSource> out;
  for (const auto& entry : fs::directory_iterator(folder, fs::directory_options::follow_directory_symlink)) {
    const auto status = fs::status(entry.path(), ec);  // follows symlinks
    if (ec || !fs::exists(status))
      throw_error(ErrorCategory::kUsage, entry.path().string(),
                  "is a dangling or looping symbolic link in --experts-dir; fix or remove it (an expert would be lost)");
    if (!fs::is_directory(status)) continue;  // loose files are not experts
    if (!fs::exists(entry.path() / kAdapterConfigName, ec))
      throw_error(ErrorCategory::kUsage, entry.path().string(),
                  "is a subfolder of --experts-dir without " + std::string(kAdapterConfigName) +
                      "; every subfolder must be an expert (move it out, or list the experts with --expert)");
    out.push_back({"", entry.path().string()});
  }
  std::sort(out.begin(), out.end(), [](const ExpertSource& a, const ExpertSource& b) { return a.folder < b.folder; });
  if (out.empty()) throw_error(ErrorCategory::kUsage, folder, "holds no expert folders");
  return out;
}

std::vector<const PeftAdapter*> ExpertBank::expert_pointers() const {
  std::vector<const PeftAdapter*> out;
  for (const auto& e : experts_) out.push_back(&e);
  return out;
}

ExpertBank ExpertBank::build(std::vector<PeftAdapter> experts, const Checkpoint* base) {
  if (experts.empty()) throw_error(ErrorCategory::kUsage, "", "no experts given");
  ExpertBank bank;
  bank.experts_ = std::move(experts);
  std::map<std::string, std::size_t> seen_names;
  for (std::size_t i = 0; i < bank.experts_.size(); ++i) {
    const PeftAdapter& e = bank.experts_[i];
    e.require_mergeable();
    if (auto [it, fresh] = seen_names.emplace(e.name(), i); !fresh)
      throw_error(ErrorCategory::kUsage, e.folder(),
                  "expert name '" + e.name() + "' is also the name of " + bank.experts_[it->second].folder() +
                      "; give each expert its own name with --expert NAME=DIR");
  }

  std::map<std::string, BankModule> modules;
  for (std::size_t i = 0; i < bank.experts_.size(); ++i) {
    const PeftAdapter& e = bank.experts_[i];
    const bool fifo = e.config().fan_in_fan_out;
    for (const LoraModule& m : e.modules()) {
      // Shape of the update in the stored layout of the base weight.
      const std::uint64_t out = m.b->shape[0], in = m.a->shape[1];
      const std::uint64_t rows = fifo ? in : out, cols = fifo ? out : in;
      BankModule& bm = modules[m.module];
      const bool first = bm.entries.empty();
      if (first) {
        bm.module = m.module;
        bm.base_tensor = m.module + ".weight";
        bm.rows = rows;
        bm.cols = cols;
        bm.fan_in_fan_out = fifo;
      } else if (bm.rows != rows || bm.cols != cols || bm.fan_in_fan_out != fifo) {
        const auto& other = bank.experts_[bm.entries.front().expert];
        throw Error(ErrorCategory::kShape, e.weights().path(), m.a->name, Error::kNoOffset,
                    "expert '" + e.name() + "' updates " + m.module + " as [" + std::to_string(rows) + ", " + std::to_string(cols) +
                        "]" + (fifo ? " (fan_in_fan_out)" : "") + " but expert '" + other.name() + "' as [" + std::to_string(bm.rows) +
                        ", " + std::to_string(bm.cols) + "]" + (bm.fan_in_fan_out ? " (fan_in_fan_out)" : ""));
      }
      const double scale = e.config().scale_for(m.module);
      if (!std::isfinite(scale) || scale == 0.0)
        throw Error(ErrorCategory::kConfig, e.config().source, m.module, Error::kNoOffset,
                    "scale alpha/r is " + std::to_string(scale) + "; it must be finite and non-zero");
      bm.entries.push_back({i, &m, scale});
    }
  }

  for (auto& [name, bm] : modules) {
    if (base) {
      const TensorLocation* where = base->find(bm.base_tensor);
      const PeftAdapter& e = bank.experts_[bm.entries.front().expert];
      if (!where)
        throw Error(ErrorCategory::kShape, e.folder(), bm.base_tensor, Error::kNoOffset,
                    "expert '" + e.name() + "' adapts " + name + " but the base checkpoint " + base->folder() + " has no tensor " + bm.base_tensor);
      const TensorInfo& t = *where->tensor;
      if (t.shape.size() != 2 || t.shape[0] != bm.rows || t.shape[1] != bm.cols)
        throw Error(ErrorCategory::kShape, e.folder(), bm.base_tensor, Error::kNoOffset,
                    "expert '" + e.name() + "' makes an update of shape [" + std::to_string(bm.rows) + ", " + std::to_string(bm.cols) +
                        "] but the base tensor is " + shape_to_string(t.shape));
      if (!is_floating(t.dtype))
        throw Error(ErrorCategory::kDtype, base->folder(), bm.base_tensor, Error::kNoOffset,
                    "base tensor has dtype " + std::string(dtype_name(t.dtype)) + "; only F32, F16, BF16 and F64 weights can be merged");
    }
    bank.modules_.push_back(std::move(bm));
  }
  return bank;
}

void ExpertBank::read_stored(const ModuleEntry& entry, Factor factor, std::span<double> out) const {
  read_factor_into(experts_[entry.expert].weights(), factor == Factor::kLoraA ? *entry.lora->a : *entry.lora->b, out);
}

ExpertFactors ExpertBank::load(const BankModule& module, const ModuleEntry& entry) const {
  const PeftAdapter& e = experts_[entry.expert];
  const RowMajor lora_a = read_factor(e.weights(), *entry.lora->a);  // r x in
  const RowMajor lora_b = read_factor(e.weights(), *entry.lora->b);  // out x r
  if (module.fan_in_fan_out) return {entry.scale * lora_a.transpose(), lora_b.transpose()};
  return {entry.scale * lora_b, lora_a};
}

std::vector<std::string> ExpertBank::modules_of(std::size_t expert) const {
  std::vector<std::string> out;
  for (const auto& m : modules_)
    for (const auto& e : m.entries)
      if (e.expert == expert) out.push_back(m.module);
  return out;
}

}  // namespace pwmerge
