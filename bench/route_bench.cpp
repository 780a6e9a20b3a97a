// Routing latency at the paper's shape: K rank-8 experts adapting the 8 cross-attention key
// projections of GR00T N1.5 (transformer_blocks.{0,2,..,14}.attn1.to_k, 1536 x 2048), one
// shared 2048-wide context of 300 valid tokens (padded to 320). Timed: Router::route on one
// and on two threads (the decision's products shared), with the exact fp32 score and the bf16
// one (AVX512-BF16; skipped where the CPU lacks it), from the loaded bank (factors cached by Router::build) to the decision; the context
// is already in memory, so no file I/O is timed. Reported per K: p50 / p95 per decision.
//
//   pwmerge_route_bench                                     K = 1, 2, 4, 8, 12, 18, 64, 256; 1 and 2 threads; f32, bf16
//   pwmerge_route_bench --benchmark_filter='K:18/'          the paper's bank
//
// The experts are written once per K to a temporary folder (outside the timed loop).
#include <pwmerge/bank.h>
#include <pwmerge/formats/json.h>
#include <pwmerge/formats/output.h>
#include <pwmerge/formats/peft.h>
#include <pwmerge/formats/safetensors_writer.h>
#include <pwmerge/router.h>

#include <benchmark/benchmark.h>

#include <Eigen/Dense>

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

namespace {
namespace fs = std::filesystem;

constexpr std::uint64_t kRank = 8, kOut = 1536, kWidth = 2048, kTokens = 320, kValid = 300;

// Deterministic uniform [-1, 1) floats (xorshift), so runs are comparable.
std::vector<float> random_floats(std::size_t n, std::uint64_t seed) {
  std::vector<float> v(n);
  std::uint64_t s = seed * 0x9E3779B97F4A7C15ull + 1;
  for (auto& x : v) {
    s ^= s << 13;
    s ^= s >> 7;
    s ^= s << 17;
    x = static_cast<float>(static_cast<double>(s >> 11) / 9007199254740992.0 * 2.0 - 1.0);
  }
  return v;
}

std::vector<std::string> scoring_modules() {
  std::vector<std::string> names;
  for (int block = 0; block < 16; block += 2)
    names.push_back("action_head.model.transformer_blocks." + std::to_string(block) + ".attn1.to_k");
  return names;
}

void write_expert(const fs::path& dir, std::size_t expert) {
  fs::create_directories(dir);
  std::vector<pwmerge::TensorPlan> plans;
  for (const auto& m : scoring_modules()) {
    const std::string key = std::string(pwmerge::kPeftKeyPrefix) + m;
    plans.push_back({key + ".lora_A.weight", pwmerge::Dtype::kF32, {kRank, kWidth}});
    plans.push_back({key + ".lora_B.weight", pwmerge::Dtype::kF32, {kOut, kRank}});
  }
  plans = pwmerge::reference_order(plans);
  pwmerge::SafetensorsWriter writer((dir / "adapter_model.safetensors").string(), plans);
  std::uint64_t seed = 1000 * expert;
  for (const auto& p : plans) {
    const auto values = random_floats(p.shape[0] * p.shape[1], ++seed);
    writer.write_tensor(p.name, std::as_bytes(std::span(values)));
  }
  writer.finish();
  const pwmerge::Json config = {{"peft_type", "LORA"}, {"r", kRank}, {"lora_alpha", 16}, {"target_modules", {"to_k"}}, {"bias", "none"}};
  pwmerge::write_text_file((dir / "adapter_config.json").string(), config.dump(2));
}

pwmerge::EpisodeContext make_context() {
  pwmerge::EpisodeContext c;
  c.tokens = kTokens;
  c.layers.push_back({"", kWidth, random_floats(kTokens * kWidth, 7)});
  c.mask.assign(kTokens, 0);
  std::fill(c.mask.begin(), c.mask.begin() + kValid, 1);
  return c;
}

void BM_Route(benchmark::State& state) {
  const auto experts = static_cast<std::size_t>(state.range(0));
  const fs::path dir = fs::temp_directory_path() / ("pwmerge-route-bench-" + std::to_string(::getpid()) + "-" + std::to_string(experts));
  std::vector<pwmerge::PeftAdapter> adapters;
  for (std::size_t t = 0; t < experts; ++t) {
    char name[32];
    std::snprintf(name, sizeof name, "expert-%03zu", t);
    write_expert(dir / name, t);
    adapters.push_back(pwmerge::PeftAdapter::open((dir / name).string()));
  }
  const pwmerge::ExpertBank bank = pwmerge::ExpertBank::build(std::move(adapters), nullptr);
  pwmerge::RouterOptions options;
  options.selection = *pwmerge::Selection::parse(experts >= 2 ? "adaptive" : "top1");
  options.precision = state.range(2) ? pwmerge::ScorePrecision::kBf16 : pwmerge::ScorePrecision::kF32;
  std::string why;
  if (!options.is_valid(experts, &why)) {
    state.SkipWithError(why.c_str());
    return;
  }
  const pwmerge::Router router = pwmerge::Router::build(bank, options);
  const pwmerge::EpisodeContext context = make_context();

  std::vector<double> ms;
  for (auto _ : state) {
    const auto start = std::chrono::steady_clock::now();
    pwmerge::RoutingDecision d = router.route(context, static_cast<unsigned>(state.range(1)));
    benchmark::DoNotOptimize(d);
    ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count());
  }
  std::sort(ms.begin(), ms.end());
  const auto at = [&ms](double q) { return ms[std::min(ms.size() - 1, static_cast<std::size_t>(q * static_cast<double>(ms.size())))]; };
  state.counters["p50_ms"] = at(0.50);
  state.counters["p95_ms"] = at(0.95);
  // Arithmetic of the A h products, the part that grows with K: 2 * (K r) * d * N per layer.
  state.counters["GFLOP"] = 2.0 * static_cast<double>(experts * kRank * kWidth * kValid) * 8 / 1e9;
  fs::remove_all(dir);
}
BENCHMARK(BM_Route)->ArgNames({"K", "threads", "bf16"})->ArgsProduct({{1, 2, 4, 8, 12, 18, 64, 256}, {1, 2}, {0, 1}})->Unit(benchmark::kMillisecond)
    ->MinTime(1.0);

}  // namespace

BENCHMARK_MAIN();
