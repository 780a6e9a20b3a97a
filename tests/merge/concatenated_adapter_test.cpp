// A concatenation merge's adapter written straight from the experts' files: each entry against
// the contract's formula evaluated here from the stored values, and the compiler's output
// against its general route (double factors, scaled, cast) byte for byte.
#include "merge/bank_fixture.h"

#include "concatenated_adapter.h"

#include <pwmerge/compiler.h>
#include <pwmerge/error.h>
#include <pwmerge/static_merge.h>

#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <filesystem>

namespace pwmerge::test {
namespace {
namespace fs = std::filesystem;

std::vector<PeftAdapter> open_all(const std::vector<std::string>& folders) {
  std::vector<PeftAdapter> out;
  for (const auto& f : folders) out.push_back(PeftAdapter::open(f));
  return out;
}

float entry(const detail::Buffer& bytes, std::size_t i) {
  float v;
  std::memcpy(&v, bytes.data.get() + i * sizeof(float), sizeof v);
  return v;
}

// The file holds f32: the values the merge reads are the specs' matrices rounded to float.
double stored(const Eigen::MatrixXd& m, Eigen::Index i, Eigen::Index j) { return static_cast<float>(m(i, j)); }

struct Spec {
  std::vector<ExpertSpec> experts;
  std::vector<double> scales;  // lora_alpha / r, or / sqrt(r) with rsLoRA
};

// Three experts of ranks 2, 3 and 1 adapting one module, one with rsLoRA: lora_A [r, in 7],
// lora_B [out 5, r]. With fan_in_fan_out (GPT-2's Conv1D) the base weight is stored [in, out].
Spec three_experts(bool fan_in_fan_out) {
  Spec s;
  const std::uint64_t ranks[] = {2, 3, 1};
  const double alphas[] = {4, 3, 5};
  for (int t = 0; t < 3; ++t) {
    ExpertSpec e{"e" + std::to_string(t), lora_config(ranks[t], alphas[t], {"q"}),
                 {{"blk.q", {random_matrix(static_cast<Eigen::Index>(ranks[t]), 7, 20 + t), random_matrix(5, static_cast<Eigen::Index>(ranks[t]), 30 + t)}}}, ""};
    if (fan_in_fan_out) e.config["fan_in_fan_out"] = true;
    if (t == 1) {
      e.config["use_rslora"] = true;
      // x = 1 exactly, for order_sensitive_coefficient's entries.
      e.factors["blk.q"].first(0, 0) = 1.0;
      e.factors["blk.q"].second(0, 0) = 1.0;
    }
    s.experts.push_back(e);
    s.scales.push_back(t == 1 ? alphas[t] / std::sqrt(static_cast<double>(ranks[t])) : alphas[t] / static_cast<double>(ranks[t]));
  }
  return s;
}

std::vector<std::string> write_experts(const TempDir& dir, const Spec& spec) {
  std::vector<std::string> folders;
  for (const auto& e : spec.experts) folders.push_back(write_expert(dir / "experts", e));
  return folders;
}

// Random values almost never show the order of the products: two orders differ by an ulp of
// double, which moves the float rounding only near a midpoint. This returns a coefficient c for
// which lambda (c (s 1)), the contract's order, and (lambda c)(s 1) round to different floats,
// so an entry x = 1 scaled by it tells the orders apart.
double order_sensitive_coefficient(double s, double lambda) {
  const double midpoint = 1.0 + std::ldexp(1.0, -24);  // halfway between 1 and the next float
  double c = midpoint / (lambda * s);
  for (int k = 0; k < 32; ++k) c = std::nextafter(c, 0.0);
  for (int k = 0; k < 64; ++k, c = std::nextafter(c, 2.0 * c))
    if (static_cast<float>(lambda * (c * s)) != static_cast<float>((lambda * c) * s)) return c;
  ADD_FAILURE() << "no order-sensitive coefficient near " << c;
  return c;
}

// Each entry as the contract states it: lora_A stacked, lora_B side by side, lambda c_t s_t on
// lora_B (on lora_A for fan_in_fan_out), products in double in that order, one rounding.
void expect_contract(const Spec& spec, const std::vector<double>& c, const std::vector<double>& lambdas, bool fan_in_fan_out,
                     const std::vector<detail::FactorBytes>& got) {
  ASSERT_EQ(got.size(), lambdas.size());
  std::size_t rank = 0;
  for (std::size_t t = 0; t < 3; ++t)
    if (c[t] != 0.0) rank += static_cast<std::size_t>(spec.experts[t].factors.at("blk.q").first.rows());
  for (std::size_t v = 0; v < lambdas.size(); ++v) {
    const auto& [a, b] = got[v];
    ASSERT_EQ(a.size, rank * 7 * sizeof(float));
    ASSERT_EQ(b.size, 5 * rank * sizeof(float));
    std::size_t at = 0;
    for (std::size_t t = 0; t < 3; ++t) {
      if (c[t] == 0.0) continue;
      const auto& [lora_a, lora_b] = spec.experts[t].factors.at("blk.q");
      const auto scaled = [&](double x) { return static_cast<float>(lambdas[v] * (c[t] * (spec.scales[t] * x))); };
      for (Eigen::Index i = 0; i < lora_a.rows(); ++i)
        for (Eigen::Index j = 0; j < 7; ++j) {
          const double x = stored(lora_a, i, j);
          const float want = fan_in_fan_out ? scaled(x) : static_cast<float>(x);
          ASSERT_EQ(entry(a, (at + static_cast<std::size_t>(i)) * 7 + static_cast<std::size_t>(j)), want) << "lora_A " << t << " " << i << " " << j;
        }
      for (Eigen::Index i = 0; i < 5; ++i)
        for (Eigen::Index j = 0; j < lora_b.cols(); ++j) {
          const double x = stored(lora_b, i, j);
          const float want = fan_in_fan_out ? static_cast<float>(x) : scaled(x);
          ASSERT_EQ(entry(b, static_cast<std::size_t>(i) * rank + at + static_cast<std::size_t>(j)), want) << "lora_B " << t << " " << i << " " << j;
        }
      at += static_cast<std::size_t>(lora_a.rows());
    }
  }
}

TEST(ConcatenatedAdapter, EveryEntryIsTheScaledStoredValueRoundedOnce) {
  for (const bool fan : {false, true}) {
    TempDir dir;
    const Spec spec = three_experts(fan);
    const std::vector<std::string> folders = write_experts(dir, spec);
    BaseSpec base;
    base.weights["blk.q.weight"] = fan ? random_matrix(7, 5, 1) : random_matrix(5, 7, 1);
    base.sharded = false;
    const Checkpoint ckpt = Checkpoint::open(write_base(dir / "base", base));
    const ExpertBank bank = ExpertBank::build(open_all(folders), &ckpt);
    const BankModule& module = bank.modules().front();
    ASSERT_EQ(module.fan_in_fan_out, fan);
    // An order-sensitive coefficient, a negative one, an expert left out (c = 0: not written).
    const double sensitive = order_sensitive_coefficient(spec.scales[1], 0.3);
    const std::vector<double> c = {0.7, sensitive, -1.0 / 3.0}, c_without_first = {0.0, sensitive, -1.0 / 3.0};
    const std::vector<double> lambdas = {1.0, 0.3, 0.8};
    expect_contract(spec, c, lambdas, fan, detail::concatenated_adapter_factors(bank, module, c, lambdas));
    expect_contract(spec, c_without_first, lambdas, fan, detail::concatenated_adapter_factors(bank, module, c_without_first, lambdas));
  }
}

// The compiler takes the direct route unless something needs the double factors: an observer
// of the update (`pwmerge run`'s proxies) or --out-rank. With an observer it takes the general
// route, which must give the same files.
TEST(ConcatenatedAdapter, CompilerOutputEqualsTheGeneralRouteByteForByte) {
  for (const bool fan : {false, true}) {
    TempDir dir;
    const Spec spec = three_experts(fan);
    const std::vector<std::string> folders = write_experts(dir, spec);
    const ExpertBank bank = ExpertBank::build(open_all(folders), nullptr);
    for (const MergeMethod method : {MergeMethod::kWA, MergeMethod::kTA}) {
      MergeOptions merge;
      merge.method = method;
      // TA's coefficients are the weights: the second is order-sensitive at lambda 0.3.
      merge.weights = {0.7, order_sensitive_coefficient(spec.scales[1], 0.3), -0.25};
      merge.lambdas = {0.3, 1.0};
      const auto op = make_static_merge(bank, merge);
      ASSERT_TRUE(op->concatenation_coefficients());
      std::string outs[2];
      for (int observed = 0; observed < 2; ++observed) {
        CompileRequest request;
        request.bank = &bank;
        request.merge = op.get();
        request.lambdas = merge.lambdas;
        int seen = 0;
        if (observed) request.observe_update = [&seen](const BankModule&, const ModuleUpdate&) { ++seen; };
        CompileOptions options;
        options.format = OutputFormat::kAdapter;
        options.out_dir = outs[observed] = dir / ("out-" + std::to_string(static_cast<int>(method)) + "-" + std::to_string(observed));
        compile(request, options);
        EXPECT_EQ(seen, observed ? 1 : 0);
      }
      std::size_t compared = 0;
      for (const auto& e : fs::recursive_directory_iterator(outs[0])) {
        if (!e.is_regular_file()) continue;
        const std::string rel = fs::relative(e.path(), outs[0]).string();
        EXPECT_EQ(read_file(outs[0] + "/" + rel), read_file(outs[1] + "/" + rel)) << rel;
        ++compared;
      }
      EXPECT_EQ(compared, 8u);  // per lambda: weights, adapter_config.json, model card, manifest
    }
  }
}

// A finite factor times a large coefficient can leave float's range: refused, nothing written.
TEST(ConcatenatedAdapter, ScaledFactorsBeyondFloatAreRefused) {
  TempDir dir;
  const Spec spec = three_experts(false);
  const std::vector<std::string> folders = write_experts(dir, spec);
  const ExpertBank bank = ExpertBank::build(open_all(folders), nullptr);
  MergeOptions merge;
  merge.method = MergeMethod::kTA;
  merge.weights = {1.0, 1e300, 1.0};
  const auto op = make_static_merge(bank, merge);
  CompileRequest request;
  request.bank = &bank;
  request.merge = op.get();
  request.lambdas = merge.lambdas;
  CompileOptions options;
  options.format = OutputFormat::kAdapter;
  options.out_dir = dir / "out";
  try {
    compile(request, options);
    FAIL() << "an infinite factor was written";
  } catch (const Error& e) {
    EXPECT_EQ(e.category(), ErrorCategory::kNumeric);
    EXPECT_NE(std::string(e.what()).find("blk.q"), std::string::npos) << e.what();
  }
  EXPECT_FALSE(fs::exists(options.out_dir));
}

}  // namespace
}  // namespace pwmerge::test
