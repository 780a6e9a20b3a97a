// Calibration inputs of the synthetic bank (synth.h): what a runtime would record at the
// inputs of every adapted layer while running each expert, with the bank's task structure.
#include "synth_detail.h"

#include <pwmerge/formats/calibration.h>
#include <pwmerge/formats/safetensors_writer.h>

#include <Eigen/Dense>

#include <algorithm>
#include <map>
#include <cmath>

namespace pwmerge::detail {
namespace {

constexpr Eigen::Index kSubspaceDims = 8;
constexpr double kNoise = 0.3;  // noise energy / signal energy = kNoise^2 (about 9%)

bool reads_vl_context(const std::string& module) {
  const std::string vl = "action_head.vl_self_attention.";
  const bool vl_qkv = module.rfind(vl, 0) == 0 &&
                      (ends_with(module, "attn1.to_q") || ends_with(module, "attn1.to_k") || ends_with(module, "attn1.to_v"));
  return vl_qkv || is_cross_attention_kv(module);
}

// tokens x d_in: unit-variance coefficients on an orthonormal-ish 8-dim subspace, plus noise.
Eigen::MatrixXd tokens_for(const std::string& module, std::size_t expert, Eigen::Index width, std::uint64_t divisor,
                           const SynthOptions& options) {
  const auto n = static_cast<Eigen::Index>(options.calib_tokens);
  Eigen::MatrixXd basis;
  if (reads_vl_context(module)) {
    basis = synth_task_basis(divisor, expert, options.seed);
  } else {
    Rng rng = rng_for(options.seed, "calib-subspace:" + module, expert);
    basis.resize(width, kSubspaceDims);
    const double scale = std::sqrt(3.0 / static_cast<double>(width));  // columns of unit norm on average
    for (Eigen::Index i = 0; i < basis.size(); ++i) basis.data()[i] = scale * rng.uniform();
  }
  Rng rng = rng_for(options.seed, "calib-tokens:" + module, expert);
  Eigen::MatrixXd coeff(n, kSubspaceDims), noise(n, width);
  for (Eigen::Index i = 0; i < coeff.size(); ++i) coeff.data()[i] = std::sqrt(3.0) * rng.uniform();
  const double noise_scale = kNoise * std::sqrt(3.0 * static_cast<double>(kSubspaceDims) / static_cast<double>(width));
  for (Eigen::Index i = 0; i < noise.size(); ++i) noise.data()[i] = noise_scale * rng.uniform();
  return coeff * basis.transpose() + noise;
}

}  // namespace

void write_synth_calibration(const std::string& path, std::uint64_t divisor, const SynthOptions& options) {
  const auto tensors = gr00t_action_head_tensors(divisor);
  std::vector<TensorPlan> plans;
  std::map<std::string, std::pair<std::string, std::size_t>> what;
  for (const auto& module : gr00t_adapted_modules(options.layout)) {
    const auto base = std::find_if(tensors.begin(), tensors.end(), [&](const SynthTensor& t) { return t.name == module + ".weight"; });
    for (std::size_t e = 0; e < options.experts; ++e) {
      const std::string name = std::string(kCalibRawPrefix) + module + "." + synth_expert_name(e, options.experts);
      plans.push_back({name, options.base_dtype, {options.calib_tokens, base->shape[1]}});
      what[name] = {module, e};
    }
  }
  SafetensorsWriter writer(path, reference_order(plans), {{"format", "pt"}, {std::string(kCalibKindKey), std::string(kCalibKindRaw)}});
  for (const auto& plan : writer.tensors()) {
    const auto& [module, expert] = what.at(plan.name);
    const Eigen::MatrixXd x = tokens_for(module, expert, static_cast<Eigen::Index>(plan.shape[1]), divisor, options);
    // Row-major floats, then the file's dtype.
    const Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> f = x.cast<float>();
    std::vector<std::byte> bytes(plan.byte_size());
    encode_from_float(plan.dtype, std::span<const float>(f.data(), static_cast<std::size_t>(f.size())), bytes);
    writer.write_tensor(plan.name, bytes);
  }
  writer.finish();
}

}  // namespace pwmerge::detail
