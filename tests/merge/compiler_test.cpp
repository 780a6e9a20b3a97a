// Compiler: checkpoint and adapter outputs re-read and compared with W0 + dW computed here.
#include "merge/bank_fixture.h"

#include <pwmerge/compiler.h>
#include <pwmerge/error.h>
#include <pwmerge/formats/checkpoint.h>
#include <pwmerge/formats/gr00t_metadata.h>
#include <pwmerge/static_merge.h>
#include <pwmerge/verify.h>

#include <gtest/gtest.h>

#include <chrono>
#include <condition_variable>
#include <mutex>

#include <filesystem>

namespace pwmerge::test {
namespace {
namespace fs = std::filesystem;

Eigen::MatrixXd f32(const Eigen::MatrixXd& m) { return m.cast<float>().cast<double>(); }

// Two experts over a two-shard base; expert 2 adapts one more module with another rank.
class CompilerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    base_spec_.weights["blk.q.weight"] = random_matrix(12, 10, 1);
    base_spec_.weights["blk.v.weight"] = random_matrix(12, 16, 2);
    base_spec_.weights["blk.norm.weight"] = random_matrix(1, 12, 3);
    base_spec_.weights["action_head.action_encoder.frozen.weight"] = random_matrix(6, 6, 4);
    base_spec_.metadata = tiny_metadata();
    base_dir_ = write_base(dir_ / "base", base_spec_);
    e1_ = {"e1", lora_config(2, 4, {"q"}), {{"blk.q", {random_matrix(2, 10, 11), random_matrix(12, 2, 12)}}}, tiny_metadata()};
    e2_ = {"e2", lora_config(3, 3, {"q", "v"}),
           {{"blk.q", {random_matrix(3, 10, 13), random_matrix(12, 3, 14)}}, {"blk.v", {random_matrix(3, 16, 15), random_matrix(12, 3, 16)}}},
           tiny_metadata()};
    experts_ = {write_expert(dir_ / "experts", e1_), write_expert(dir_ / "experts", e2_)};
  }

  // dW of one module computed densely from the specs: sum_t c_t s_t B_t A_t.
  Eigen::MatrixXd expected_update(const std::string& module, const std::vector<double>& c) const {
    Eigen::MatrixXd sum = Eigen::MatrixXd::Zero(12, module == "blk.q" ? 10 : 16);
    const ExpertSpec* specs[] = {&e1_, &e2_};
    for (int t = 0; t < 2; ++t) {
      const auto it = specs[t]->factors.find(module);
      if (it == specs[t]->factors.end()) continue;
      const double scale = specs[t]->config["lora_alpha"].get<double>() / specs[t]->config["r"].get<double>();
      sum += c[static_cast<std::size_t>(t)] * scale * f32(it->second.second) * f32(it->second.first);
    }
    return sum;
  }

  CompileReport run(const MergeOptions& merge, CompileOptions options, bool with_base = true) {
    std::vector<PeftAdapter> adapters;
    for (const auto& e : experts_) adapters.push_back(PeftAdapter::open(e));
    std::optional<Checkpoint> base;
    if (with_base) base.emplace(Checkpoint::open(base_dir_));
    const ExpertBank bank = ExpertBank::build(std::move(adapters), base ? &*base : nullptr);
    CompileRequest request;
    request.bank = &bank;
    request.base = base ? &*base : nullptr;
    request.profile = builtin_gr00t_n15_profile();
    const auto method = make_static_merge(bank, merge);
    request.merge = method.get();
    request.lambdas = merge.lambdas;
    return compile(request, options);
  }

  TempDir dir_;
  BaseSpec base_spec_;
  std::string base_dir_;
  ExpertSpec e1_, e2_;
  std::vector<std::string> experts_;
};

TEST_F(CompilerTest, CheckpointEqualsW0PlusLambdaDeltaAndCopiesTheRest) {
  MergeOptions merge;
  merge.method = MergeMethod::kTA;
  merge.weights = {0.5, 2.0};
  merge.lambdas = {0.8};
  CompileOptions options;
  options.out_dir = dir_ / "out";
  const CompileReport report = run(merge, options);
  EXPECT_EQ(report.merged_tensors, 2u);
  EXPECT_EQ(report.copied_shards, 1u);  // the shard holding only the frozen tensor

  const Checkpoint out = Checkpoint::open(options.out_dir);
  const auto shard = SafetensorsFile::open(options.out_dir + "/" + shard_file_name(1, 2));
  for (const std::string module : {"blk.q", "blk.v"}) {
    const Eigen::MatrixXd expected = f32(base_spec_.weights[module + ".weight"]) + expected_update(module, {0.4, 1.6});
    const Eigen::MatrixXd got = read_matrix(shard, module + ".weight");
    EXPECT_LT((got - expected).cwiseAbs().maxCoeff(), 1e-5) << module;
  }
  // Untouched tensors and the whole frozen shard are byte-identical, files copied verbatim.
  const auto base_shard = SafetensorsFile::open(base_dir_ + "/" + shard_file_name(1, 2));
  const auto a = base_shard.data(base_shard.at("blk.norm.weight")), b = shard.data(shard.at("blk.norm.weight"));
  EXPECT_TRUE(std::equal(a.begin(), a.end(), b.begin(), b.end()));
  EXPECT_EQ(read_file(options.out_dir + "/" + shard_file_name(2, 2)), read_file(base_dir_ + "/" + shard_file_name(2, 2)));
  EXPECT_EQ(read_file(options.out_dir + "/config.json"), read_file(base_dir_ + "/config.json"));
  EXPECT_EQ(read_file(options.out_dir + "/model.safetensors.index.json"), read_file(base_dir_ + "/model.safetensors.index.json"));
  EXPECT_EQ(read_file(options.out_dir + "/" + std::string(kGr00tMetadataPath)), read_file(base_dir_ + "/" + std::string(kGr00tMetadataPath)));
  // Same tensor order as the base shard, format metadata present.
  ASSERT_EQ(shard.tensors().size(), base_shard.tensors().size());
  for (std::size_t i = 0; i < shard.tensors().size(); ++i) EXPECT_EQ(shard.tensors()[i].name, base_shard.tensors()[i].name);
  EXPECT_EQ(shard.metadata().at("format"), "pt");
  // Manifest: method, frozen tensor proof, and verify passes.
  const Json manifest = read_json_file(options.out_dir + "/pwmerge.json");
  EXPECT_EQ(manifest["merge"]["method"], "ta");
  EXPECT_EQ(manifest["interface"]["verified"], true);
  ASSERT_EQ(manifest["interface"]["frozen_tensors"].size(), 1u);
  EXPECT_EQ(manifest["interface"]["frozen_tensors"][0]["name"], "action_head.action_encoder.frozen.weight");
  const VerifyReport verify = verify_output(base_dir_, options.out_dir);
  EXPECT_TRUE(verify.ok()) << (verify.problems.empty() ? "" : verify.problems.front());
  EXPECT_EQ(verify.frozen_tensors_checked, 1u);
}

TEST_F(CompilerTest, DtypeOptionConvertsMergedTensorsOnlyAndFixesTotalSize) {
  CompileOptions options;
  options.out_dir = dir_ / "out";
  options.dtype = OutputDtype::kBF16;
  run(MergeOptions{}, options);
  const Checkpoint out = Checkpoint::open(options.out_dir);  // validates total_size against the shards
  EXPECT_EQ(out.at("blk.q.weight").tensor->dtype, Dtype::kBF16);
  EXPECT_EQ(out.at("blk.norm.weight").tensor->dtype, Dtype::kF32);
  const Eigen::MatrixXd expected = f32(base_spec_.weights["blk.v.weight"]) + expected_update("blk.v", {0.5, 0.5});
  const auto shard = SafetensorsFile::open(options.out_dir + "/" + shard_file_name(1, 2));
  EXPECT_LT((read_matrix(shard, "blk.v.weight") - expected).cwiseAbs().maxCoeff(), 1e-2);
  const Json index = read_json_file(options.out_dir + "/model.safetensors.index.json");
  std::uint64_t total = 0;
  for (const auto& s : out.shards())
    for (const auto& t : s.tensors()) total += t.byte_size();
  EXPECT_EQ(index["metadata"]["total_size"].get<std::uint64_t>(), total);
}

TEST_F(CompilerTest, AdapterOutputAppliesToTheSameUpdateWithScaleOne) {
  CompileOptions options;
  options.out_dir = dir_ / "adapter";
  options.format = OutputFormat::kAdapter;
  run(MergeOptions{}, options, /*with_base=*/false);
  const PeftAdapter merged = PeftAdapter::open(options.out_dir);
  ASSERT_EQ(merged.modules().size(), 2u);
  for (const auto& m : merged.modules()) {
    EXPECT_DOUBLE_EQ(merged.config().scale_for(m.module), 1.0) << m.module;
    const Eigen::MatrixXd applied = read_matrix(merged.weights(), m.b->name) * read_matrix(merged.weights(), m.a->name);
    const Eigen::MatrixXd expected = expected_update(m.module, {0.5, 0.5});
    EXPECT_LT((applied - expected).norm(), 1e-5 * expected.norm()) << m.module;
  }
  // Ranks differ per module (q: 2+3 = 5, v: 3): the most common rank is r, the other in rank_pattern.
  EXPECT_NE(merged.find("blk.q")->rank(), merged.find("blk.v")->rank());
  EXPECT_EQ(merged.config().rank_pattern.size(), 1u);
  EXPECT_EQ(read_file(options.out_dir + "/" + std::string(kGr00tMetadataPath)),
            read_file(experts_[0] + "/" + std::string(kGr00tMetadataPath)));
}

TEST_F(CompilerTest, OutRankTruncatesAndReportsDroppedEnergy) {
  CompileOptions options;
  options.out_dir = dir_ / "adapter";
  options.format = OutputFormat::kAdapter;
  options.out_rank = 1;
  const CompileReport report = run(MergeOptions{}, options, false);
  for (const auto& m : report.modules) {
    EXPECT_EQ(m.rank, 1);
    const Eigen::MatrixXd dense = expected_update(m.module, {0.5, 0.5});
    Eigen::JacobiSVD<Eigen::MatrixXd> svd(dense);
    const Eigen::VectorXd s = svd.singularValues();
    EXPECT_NEAR(m.dropped_energy_fraction, 1.0 - s(0) * s(0) / s.squaredNorm(), 1e-9) << m.module;
  }
}

TEST_F(CompilerTest, OutputBytesDoNotDependOnThreads) {
  CompileOptions one, four;
  one.out_dir = dir_ / "one";
  one.threads = 1;
  four.out_dir = dir_ / "four";
  four.threads = 4;
  run(MergeOptions{}, one);
  run(MergeOptions{}, four);
  std::vector<std::string> names;
  for (const auto& e : fs::recursive_directory_iterator(one.out_dir))
    if (e.is_regular_file()) names.push_back(fs::relative(e.path(), one.out_dir).string());
  ASSERT_GE(names.size(), 5u);
  for (const auto& n : names) EXPECT_EQ(read_file(one.out_dir + "/" + n), read_file(four.out_dir + "/" + n)) << n;
}

TEST_F(CompilerTest, ExistingDestinationIsRefusedUnlessForced) {
  CompileOptions options;
  options.out_dir = dir_ / "out";
  fs::create_directories(options.out_dir);
  write_file(options.out_dir + "/keep.txt", std::string("mine"));
  try {
    run(MergeOptions{}, options);
    FAIL();
  } catch (const Error& e) {
    EXPECT_EQ(e.category(), ErrorCategory::kUsage);
  }
  EXPECT_EQ(read_file(options.out_dir + "/keep.txt").size(), 4u);
  options.force = true;
  run(MergeOptions{}, options);
  EXPECT_FALSE(fs::exists(options.out_dir + "/keep.txt"));
  EXPECT_TRUE(fs::exists(options.out_dir + "/pwmerge.json"));
  for (const auto& e : fs::directory_iterator(dir_.path()))
    EXPECT_EQ(e.path().filename().string().find(".pwmerge-tmp"), std::string::npos) << e.path();
}

TEST_F(CompilerTest, FailureMidwayLeavesNothingAtTheDestination) {
  // A NaN in the second expert's factors is found while modules are being merged.
  Eigen::MatrixXd bad = e2_.factors["blk.v"].first;
  bad(0, 0) = std::numeric_limits<double>::infinity();
  e2_.factors["blk.v"].first = bad;
  fs::remove_all(experts_[1]);
  experts_[1] = write_expert(dir_ / "experts", e2_);
  CompileOptions options;
  options.out_dir = dir_ / "out";
  EXPECT_THROW(run(MergeOptions{}, options), Error);
  EXPECT_FALSE(fs::exists(options.out_dir));
  for (const auto& e : fs::directory_iterator(dir_.path()))
    EXPECT_EQ(e.path().filename().string().find(".pwmerge-tmp"), std::string::npos) << e.path();
}

TEST_F(CompilerTest, CheckpointOutputNeedsABase) {
  CompileOptions options;
  options.out_dir = dir_ / "out";
  std::string error;
  EXPECT_FALSE(options.is_valid(false, &error));
  EXPECT_NE(error.find("--base"), std::string::npos);
  options.format = OutputFormat::kAdapter;
  options.dtype = OutputDtype::kBF16;
  EXPECT_FALSE(options.is_valid(false, &error));
}

// A merge whose update of one module cannot get its memory, as a real one would on a machine
// too small for it: std::bad_alloc names nothing, so the compiler must name the module.
class OutOfMemoryMerge final : public Merge {
 public:
  explicit OutOfMemoryMerge(const Merge& inner) : inner_(inner) {}
  ModuleUpdate update(const BankModule& module) const override {
    if (module.module == "blk.v") throw std::bad_alloc();
    return inner_.update(module);
  }
  Json record() const override { return inner_.record(); }

 private:
  const Merge& inner_;
};

TEST_F(CompilerTest, OutOfMemoryNamesTheModuleAndLeavesNothing) {
  std::vector<PeftAdapter> adapters;
  for (const auto& e : experts_) adapters.push_back(PeftAdapter::open(e));
  const Checkpoint base = Checkpoint::open(base_dir_);
  const ExpertBank bank = ExpertBank::build(std::move(adapters), &base);
  const auto ta = make_static_merge(bank, MergeOptions{});
  const OutOfMemoryMerge merge(*ta);
  CompileRequest request;
  request.bank = &bank;
  request.base = &base;
  request.profile = builtin_gr00t_n15_profile();
  request.merge = &merge;
  request.lambdas = {1.0};
  for (const OutputFormat format : {OutputFormat::kCheckpoint, OutputFormat::kAdapter}) {
    CompileOptions options;
    options.out_dir = dir_ / (format == OutputFormat::kCheckpoint ? "oom-checkpoint" : "oom-adapter");
    options.format = format;
    try {
      compile(request, options);
      ADD_FAILURE() << "a module without memory compiled";
    } catch (const Error& e) {
      EXPECT_EQ(e.category(), ErrorCategory::kIo);
      EXPECT_EQ(e.tensor(), "blk.v.weight");
      // 12 x 16 weights as float: 768 bytes.
      EXPECT_NE(std::string(e.what()).find("out of memory merging this module: its weights alone take 768 bytes"), std::string::npos)
          << e.what();
    }
    EXPECT_FALSE(std::filesystem::exists(options.out_dir));
    for (const auto& entry : std::filesystem::directory_iterator(dir_.path()))
      EXPECT_EQ(entry.path().filename().string().find(".pwmerge-"), std::string::npos) << entry.path();  // no staging folder left
  }
}

// A merge that claims a working set and records how many of its updates run at once. Each
// update waits up to `wait` for another to be running: where the budget lets two run together
// the wait ends as soon as the second starts (a long bound, so a loaded machine cannot hide
// it); where it must not, a short one shows that no second started meanwhile.
class ConcurrencyProbe final : public Merge {
 public:
  ConcurrencyProbe(const Merge& inner, std::uint64_t bytes, std::chrono::milliseconds wait) : inner_(inner), bytes_(bytes), wait_(wait) {}
  ModuleUpdate update(const BankModule& module) const override {
    {
      std::unique_lock lock(mutex_);
      most_ = std::max(most_, ++running_);
      changed_.notify_all();
      changed_.wait_for(lock, wait_, [&] { return running_ >= 2; });
    }
    ModuleUpdate u = inner_.update(module);
    std::lock_guard lock(mutex_);
    --running_;
    return u;
  }
  std::uint64_t working_set_bytes(const BankModule&) const override { return bytes_; }
  Json record() const override { return inner_.record(); }
  int most_at_once() const { return most_; }

 private:
  const Merge& inner_;
  const std::uint64_t bytes_;
  const std::chrono::milliseconds wait_;
  mutable std::mutex mutex_;
  mutable std::condition_variable changed_;
  mutable int running_ = 0, most_ = 0;
};

TEST_F(CompilerTest, MemoryBudgetBoundsTheModulesMergedAtOnceAndChangesNoByte) {
  std::vector<PeftAdapter> adapters;
  for (const auto& e : experts_) adapters.push_back(PeftAdapter::open(e));
  const ExpertBank bank = ExpertBank::build(std::move(adapters), nullptr);
  const auto ties = make_static_merge(bank, [] {
    MergeOptions o;
    o.method = MergeMethod::kTIES;
    return o;
  }());
  constexpr std::uint64_t kMegabyte = 1 << 20;
  // budget, each module's working set, how many modules may run at once (two threads, two modules)
  const struct {
    std::uint64_t budget, working_set;
    int at_once;
  } cases[] = {{1024 * kMegabyte, kMegabyte, 2}, {kMegabyte, kMegabyte, 1}, {1024, kMegabyte, 1}, {0, 1, 1}};
  std::vector<fs::path> outputs;
  for (const auto& c : cases) {
    const ConcurrencyProbe probe(*ties, c.working_set, std::chrono::milliseconds(c.at_once == 2 ? 20000 : 300));
    CompileRequest request;
    request.bank = &bank;
    request.merge = &probe;
    CompileOptions options;
    options.out_dir = dir_ / ("budget-" + std::to_string(outputs.size()));
    options.format = OutputFormat::kAdapter;
    options.threads = 2;
    options.memory_budget = c.budget;
    compile(request, options);  // a module larger than the whole budget still runs, alone
    EXPECT_EQ(probe.most_at_once(), c.at_once) << "budget " << c.budget << ", working set " << c.working_set;
    outputs.push_back(options.out_dir);
  }
  for (std::size_t i = 1; i < outputs.size(); ++i)
    EXPECT_EQ(read_file(outputs[i] / "adapter_model.safetensors"), read_file(outputs[0] / "adapter_model.safetensors")) << i;
}

}  // namespace
}  // namespace pwmerge::test
