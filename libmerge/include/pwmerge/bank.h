// pwmerge/bank.h — a bank of LoRA experts aligned module by module.
//
// Each expert is a PEFT adapter folder. The bank pairs every adapted module with its base
// tensor "<module>.weight", folds each expert's scale into its factors and states every update
// in the base tensor's own layout:
//     dW_t = B_t A_t,   B_t = scale_t * lora_B  (m x r_t),   A_t = lora_A  (r_t x n)
// where [m, n] is the base weight's shape. For fan_in_fan_out adapters (GPT-2 Conv1D, weight
// stored [in, out]) the update is transposed: B_t = scale_t * lora_A^T, A_t = lora_B^T.
//
// Contract
//  * build() validates without reading factor values: every expert mergeable (see
//    PeftAdapter::require_mergeable), module shapes consistent with the base (or, without a
//    base, across experts), base tensors 2-D and floating. Errors name the expert and tensor.
//  * load() reads one expert's factors of one module in double precision and throws kNumeric
//    naming the expert file and tensor on NaN/Inf. read_stored() reads one factor as the file
//    stores it (no scale, no transpose), with the same checks: load() is built on it.
//  * Experts may adapt different module sets with different ranks; modules are in name order,
//    each listing the experts that adapt it in expert order.
#pragma once

#include <pwmerge/formats/checkpoint.h>
#include <pwmerge/formats/peft.h>

#include <Eigen/Dense>

#include <span>
#include <string>
#include <vector>

namespace pwmerge {

struct ExpertFactors {
  Eigen::MatrixXd b;  // m x r, scale folded in
  Eigen::MatrixXd a;  // r x n
};

struct ModuleEntry {
  std::size_t expert;       // index into ExpertBank::experts()
  const LoraModule* lora;   // owned by that expert
  double scale;             // alpha/r or alpha/sqrt(r), per-module patterns applied
};

struct BankModule {
  std::string module;       // e.g. action_head.model.transformer_blocks.0.attn1.to_k
  std::string base_tensor;  // module + ".weight"
  std::uint64_t rows = 0;   // m: rows of the base weight as stored
  std::uint64_t cols = 0;   // n
  bool fan_in_fan_out = false;
  std::vector<ModuleEntry> entries;  // expert order
  std::uint64_t total_rank() const;
};

class ExpertBank {
 public:
  // `base` may be null (adapter-only merge: shapes are then checked across experts only).
  static ExpertBank build(std::vector<PeftAdapter> experts, const Checkpoint* base);
  // Move-only: module entries point into the experts it owns.
  ExpertBank(ExpertBank&&) = default;
  ExpertBank& operator=(ExpertBank&&) = default;
  ExpertBank(const ExpertBank&) = delete;
  ExpertBank& operator=(const ExpertBank&) = delete;

  const std::vector<PeftAdapter>& experts() const { return experts_; }
  const std::vector<BankModule>& modules() const { return modules_; }
  std::size_t size() const { return experts_.size(); }
  std::vector<const PeftAdapter*> expert_pointers() const;

  ExpertFactors load(const BankModule& module, const ModuleEntry& entry) const;
  // lora_A ([r, in]) or lora_B ([out, r]) of one expert's module, decoded exactly to double,
  // row-major into `out` (exactly the tensor's element count).
  enum class Factor { kLoraA, kLoraB };
  void read_stored(const ModuleEntry& entry, Factor factor, std::span<double> out) const;
  // Names of the modules each expert adapts, for reports.
  std::vector<std::string> modules_of(std::size_t expert) const;

 private:
  ExpertBank() = default;
  std::vector<PeftAdapter> experts_;
  std::vector<BankModule> modules_;
};

// One expert as the user gave it.
struct ExpertSource {
  std::string name;    // "" = default_expert_name(folder)
  std::string folder;  // a local folder (a Hub id already resolved to its cache snapshot)
  PeftAdapter open() const { return PeftAdapter::open(folder, name); }
};

// "NAME=DIR" or "DIR"; DIR may be a Hub id ("org/name[@rev]", resolved offline from the local
// Hugging Face cache and then named after the repository unless NAME is given). An argument
// that names an existing path is always a path, even with '=' in it.
ExpertSource parse_expert_argument(const std::string& argument);

// Every subfolder of `folder` (symbolic links followed) in name order. Each must hold
// adapter_config.json (an adapter folder or a trainer's run folder with the adapter at its
// root): one that does not is a kUsage error naming it, because a merge that quietly drops an
// expert is lost work.
std::vector<ExpertSource> list_expert_folders(const std::string& folder);

}  // namespace pwmerge
