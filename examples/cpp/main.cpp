// pwmerge_consumer OUT_DIR: synthesises the tiny two-expert GR00T bank with the installed
// library, merges it with WA into an adapter, and checks one module's merged update against
// the mean of the experts' B A formed here. Exit 0 only when both agree.
#include <pwmerge/bank.h>
#include <pwmerge/compiler.h>
#include <pwmerge/error.h>
#include <pwmerge/formats/checkpoint.h>
#include <pwmerge/formats/peft.h>
#include <pwmerge/static_merge.h>
#include <pwmerge/synth.h>
#include <pwmerge/version.h>

#include <cstdio>
#include <filesystem>

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: pwmerge_consumer OUT_DIR\n");
    return 2;
  }
  namespace fs = std::filesystem;
  const fs::path out = argv[1];
  try {
    fs::create_directories(out);
    pwmerge::SynthOptions synth;
    synth.experts = 2;
    synth.out_dir = (out / "bank").string();
    synth.force = true;
    pwmerge::synthesize(synth);

    std::vector<pwmerge::PeftAdapter> experts;
    for (const auto& e : pwmerge::list_expert_folders((out / "bank" / "experts").string())) experts.push_back(e.open());
    const pwmerge::ExpertBank bank = pwmerge::ExpertBank::build(std::move(experts), nullptr);
    pwmerge::MergeOptions options;  // WA: the mean of the experts' updates
    const auto merge = pwmerge::make_static_merge(bank, options);

    const pwmerge::BankModule& module = bank.modules().front();
    const pwmerge::ModuleUpdate update = merge->update(module);
    Eigen::MatrixXd mean = Eigen::MatrixXd::Zero(static_cast<Eigen::Index>(module.rows), static_cast<Eigen::Index>(module.cols));
    for (const auto& entry : module.entries) {
      const pwmerge::ExpertFactors f = bank.load(module, entry);
      mean += f.b * f.a / static_cast<double>(bank.size());
    }
    const double error = (update.low_rank.b * update.low_rank.a - mean).norm() / mean.norm();

    pwmerge::CompileRequest request;
    request.bank = &bank;
    request.merge = merge.get();
    pwmerge::CompileOptions compile;
    compile.format = pwmerge::OutputFormat::kAdapter;
    compile.out_dir = (out / "merged").string();
    compile.force = true;
    const pwmerge::CompileReport report = pwmerge::compile(request, compile);
    std::printf("pwmerge %s: %s, %zu modules merged, relative error of %s against the dense mean: %.3g\n", pwmerge::kVersion,
                report.out_dir.c_str(), report.merged_tensors, module.module.c_str(), error);
    return error < 1e-12 && fs::exists(out / "merged" / "adapter_model.safetensors") ? 0 : 1;
  } catch (const pwmerge::Error& e) {
    std::fprintf(stderr, "pwmerge_consumer: %s\n", e.what());
    return 1;
  }
}
