// Micro-benchmarks of the per-module kernels of `pwmerge static`, at GR00T N1.5 shapes with
// 18 rank-8 experts (the paper's bank). Factors are random and generated outside the timed
// loops; every kernel runs single-threaded, as one compiler worker runs it.
//
//   pwmerge_bench                                   all benchmarks
//   pwmerge_bench --benchmark_filter=CoreSpace      one family
#include <pwmerge/core_space.h>
#include <pwmerge/formats/dtype.h>
#include <pwmerge/low_rank.h>
#include <pwmerge/nonlinear_operators.h>
#include <pwmerge/methods.h>
#include <pwmerge/operators.h>
#include <pwmerge/static_merge.h>
#include <pwmerge/ssr.h>
#include <pwmerge/routing_messages.h>

#include <benchmark/benchmark.h>

#include <Eigen/Dense>

#include <cstdint>
#include <string>
#include <vector>

namespace {

constexpr int kExperts = 18;
constexpr int kRank = 8;

// Deterministic uniform [-1, 1) matrix (xorshift), so runs are comparable.
Eigen::MatrixXd random_matrix(Eigen::Index rows, Eigen::Index cols, std::uint64_t seed) {
  Eigen::MatrixXd m(rows, cols);
  std::uint64_t s = seed * 0x9E3779B97F4A7C15ull + 1;
  for (Eigen::Index i = 0; i < m.size(); ++i) {
    s ^= s << 13;
    s ^= s >> 7;
    s ^= s << 17;
    m.data()[i] = static_cast<double>(s >> 11) / 9007199254740992.0 * 2.0 - 1.0;
  }
  return m;
}

std::vector<pwmerge::ExpertFactors> make_bank(Eigen::Index m, Eigen::Index n) {
  std::vector<pwmerge::ExpertFactors> experts;
  for (int t = 0; t < kExperts; ++t)
    experts.push_back({0.01 * random_matrix(m, kRank, 2 * t + 1), 0.01 * random_matrix(kRank, n, 2 * t + 2)});
  return experts;
}

void shape_args(benchmark::internal::Benchmark* b) {
  b->ArgNames({"m", "n"});
  for (auto [m, n] : {std::pair{1536, 1536}, {1536, 2048}, {6144, 1536}, {2048, 8192}}) b->Args({m, n});
  b->Unit(benchmark::kMillisecond);
}

// What one worker does per module for WA before the fold: Core Space of the 18 experts,
// linear merge of the cores, merged factors B' = U_B M, A' = V_A^T.
void BM_CoreSpaceLinearMerge(benchmark::State& state) {
  const auto experts = make_bank(state.range(0), state.range(1));
  const std::vector<double> c(kExperts, 1.0 / kExperts);
  for (auto _ : state) {
    const pwmerge::CoreSpace space = pwmerge::build_core_space(experts);
    const Eigen::MatrixXd merged = pwmerge::linear_merge(space.cores, c);
    pwmerge::LowRankUpdate update = space.reconstruct_factors(merged);
    benchmark::DoNotOptimize(update.b.data());
    benchmark::DoNotOptimize(update.a.data());
  }
}
BENCHMARK(BM_CoreSpaceLinearMerge)->Apply(shape_args);

// The two parts separately.
void BM_BuildCoreSpace(benchmark::State& state) {
  const auto experts = make_bank(state.range(0), state.range(1));
  for (auto _ : state) {
    pwmerge::CoreSpace space = pwmerge::build_core_space(experts);
    benchmark::DoNotOptimize(space.cores.data());
  }
}
BENCHMARK(BM_BuildCoreSpace)->Apply(shape_args);

void BM_LinearMergeOfCores(benchmark::State& state) {
  const auto experts = make_bank(state.range(0), state.range(1));
  const pwmerge::CoreSpace space = pwmerge::build_core_space(experts);
  const std::vector<double> c(kExperts, 1.0 / kExperts);
  for (auto _ : state) {
    Eigen::MatrixXd merged = pwmerge::linear_merge(space.cores, c);
    benchmark::DoNotOptimize(merged.data());
  }
}
BENCHMARK(BM_LinearMergeOfCores)->Apply(shape_args);

// TIES on the cores of K rank-8 experts (R = 8K, cores R x R of rank 8), density 0.2: the
// elementwise part of a Core Space TIES merge, which grows as K^3 r^2 (issue 16).
void BM_TiesOfCores(benchmark::State& state) {
  const auto k = static_cast<int>(state.range(0));
  const Eigen::Index r_total = Eigen::Index{kRank} * k;
  std::vector<Eigen::MatrixXd> cores;
  for (int t = 0; t < k; ++t) cores.push_back(random_matrix(r_total, kRank, 2 * t + 1) * random_matrix(kRank, r_total, 2 * t + 2));
  for (auto _ : state) {
    Eigen::MatrixXd merged = pwmerge::ties_merge(cores, 0.2, pwmerge::SignMethod::kMass, nullptr);
    benchmark::DoNotOptimize(merged.data());
  }
  state.counters["entries_per_s"] = benchmark::Counter(static_cast<double>(k) * static_cast<double>(r_total * r_total),
                                                       benchmark::Counter::kIsIterationInvariantRate);
}
BENCHMARK(BM_TiesOfCores)->ArgName("K")->Arg(18)->Arg(36)->Arg(72)->Unit(benchmark::kMillisecond);

// For comparison: the dense weight-space mean sum_t c_t B_t A_t (what densifying tools do).
void BM_DenseWeightSpaceMean(benchmark::State& state) {
  const auto experts = make_bank(state.range(0), state.range(1));
  for (auto _ : state) {
    Eigen::MatrixXd sum = Eigen::MatrixXd::Zero(state.range(0), state.range(1));
    for (const auto& e : experts) sum.noalias() += (1.0 / kExperts) * (e.b * e.a);
    benchmark::DoNotOptimize(sum.data());
  }
}
BENCHMARK(BM_DenseWeightSpaceMean)->Apply(shape_args);

// --out-rank: best rank-k approximation of a merged rank-144 update.
void BM_TruncateUpdate(benchmark::State& state) {
  const auto experts = make_bank(state.range(0), state.range(1));
  const pwmerge::CoreSpace space = pwmerge::build_core_space(experts);
  const pwmerge::LowRankUpdate update = space.reconstruct_factors(pwmerge::linear_merge(space.cores, std::vector<double>(kExperts, 1.0)));
  for (auto _ : state) {
    pwmerge::TruncationReport report;
    pwmerge::LowRankUpdate t = pwmerge::truncate_update(update, 16, &report);
    benchmark::DoNotOptimize(t.b.data());
  }
}
BENCHMARK(BM_TruncateUpdate)->Apply(shape_args);

// The thin SVD every factorisation goes through (LAPACK's dgesdd), beside Eigen's BDCSVD, which
// it replaced (Eigen 3.4.0's misreads exactly rank-deficient matrices): square n x n.
void BM_ThinSvd(benchmark::State& state) {
  const Eigen::MatrixXd x = random_matrix(state.range(0), state.range(0), 11);
  for (auto _ : state) {
    if (state.range(1) == 0) {
      pwmerge::ThinSvd svd = pwmerge::thin_svd(x);
      benchmark::DoNotOptimize(svd.u.data());
    } else {
      Eigen::BDCSVD<Eigen::MatrixXd> svd(x, Eigen::ComputeThinU | Eigen::ComputeThinV);
      benchmark::DoNotOptimize(svd.matrixU().data());
    }
  }
}
BENCHMARK(BM_ThinSvd)->ArgNames({"n", "eigen_bdcsvd"})->ArgsProduct({{144, 576, 1536}, {0, 1}})->Unit(benchmark::kMillisecond);

// The fold of one 6144 x 1536 module as the compiler does it: float W0 (row-major) += B A with
// B (m x k) and A (k x n) cast to float. k = 144 (18 experts x rank 8) and k = 8.
void BM_Fold(benchmark::State& state) {
  using RowMajorF = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  const Eigen::Index m = 6144, n = 1536, k = state.range(0);
  RowMajorF w = random_matrix(m, n, 7).cast<float>();
  const Eigen::MatrixXd b = 0.01 * random_matrix(m, k, 8);
  const Eigen::MatrixXd a = 0.01 * random_matrix(k, n, 9);
  for (auto _ : state) {
    const Eigen::MatrixXf bf = b.cast<float>();
    const RowMajorF af = a.cast<float>();
    w.noalias() += bf * af;
    benchmark::DoNotOptimize(w.data());
    benchmark::ClobberMemory();
  }
  state.counters["GFLOP/s"] = benchmark::Counter(2.0 * static_cast<double>(m * n * k), benchmark::Counter::kIsIterationInvariantRate,
                                                 benchmark::Counter::kIs1000);
}
BENCHMARK(BM_Fold)->ArgName("k")->Arg(144)->Arg(8)->Unit(benchmark::kMillisecond);

// bf16 decode + encode of one 6144 x 1536 module (what the fold costs around the GEMM).
void BM_Bf16DecodeEncode(benchmark::State& state) {
  const std::size_t count = 6144u * 1536u;
  std::vector<float> values(count);
  const Eigen::MatrixXd r = random_matrix(static_cast<Eigen::Index>(count), 1, 10);
  for (std::size_t i = 0; i < count; ++i) values[i] = static_cast<float>(r(static_cast<Eigen::Index>(i), 0));
  std::vector<std::byte> bytes(count * 2);
  pwmerge::encode_from_float(pwmerge::Dtype::kBF16, values, bytes);
  for (auto _ : state) {
    pwmerge::decode_to_float(pwmerge::Dtype::kBF16, bytes, values);
    pwmerge::encode_from_float(pwmerge::Dtype::kBF16, values, bytes);
    benchmark::DoNotOptimize(bytes.data());
  }
  state.SetBytesProcessed(static_cast<std::int64_t>(state.iterations()) * static_cast<std::int64_t>(count) * 2);
}
BENCHMARK(BM_Bf16DecodeEncode)->Unit(benchmark::kMillisecond);

// What `pwmerge serve` adds to a routing decision for the paper's context shape (one shared
// 2048-wide context of 300 tokens): checking and decoding the wire bytes, then the conversion
// to an EpisodeContext. The decision itself is the router's cost.
void BM_ServeContextDecode(benchmark::State& state) {
  constexpr std::uint64_t kTokens = 300, kWidth = 2048;
  pwmerge::EpisodeContext context;
  context.tokens = kTokens;
  const Eigen::MatrixXd r = random_matrix(static_cast<Eigen::Index>(kTokens * kWidth), 1, 11);
  context.layers = {{"", kWidth, std::vector<float>(r.data(), r.data() + r.size())}};
  const auto message = pwmerge::context_message(1, context);
  std::vector<std::uint8_t> bytes(static_cast<std::size_t>(message.getEncodedSize()));
  message.encode(bytes.data(), 0, static_cast<int>(bytes.size()));
  for (auto _ : state) {
    const pwmerge::EpisodeContext decoded = pwmerge::context_from_message(pwmerge::decode_context(bytes.data(), bytes.size()));
    benchmark::DoNotOptimize(decoded.layers.front().values.data());
  }
  state.SetBytesProcessed(static_cast<std::int64_t>(state.iterations()) * static_cast<std::int64_t>(bytes.size()));
}
BENCHMARK(BM_ServeContextDecode)->Unit(benchmark::kMicrosecond);

}  // namespace

// The nonlinear methods on one 1536 x 1536 module, in Core Space and in weight space. Core
// Space runs the operator on 144 x 144 cores, weight space on the dense 1536 x 1536 updates;
// TIES is basis dependent and ISO / TSV see a different spectrum in full space, so the two
// differ: the counter rel_diff_vs_core = ||dW_weight - dW_core||_F / ||dW_core||_F reports by
// how much (measured in the weight-space rows, against the Core Space result).
// Every nonlinear static method in the registry (pwmerge/methods.h) with its default
// parameters (a parameter without a default gets the parameter's shared one: density 0.2);
// ssr needs calibration statistics and has its own benchmarks below, and nuslerp, which takes
// exactly two experts, is not registered for this 18-expert bank.
pwmerge::MergeOptions default_options(const std::string& method, pwmerge::MergeSpace space = pwmerge::MergeSpace::kCore) {
  const pwmerge::MethodInfo& info = *pwmerge::find_merge_method(method);
  pwmerge::MergeOptions o;
  o.method = *info.method;
  o.space = space;
  for (const auto& p : info.parameters)
    if (const auto field = pwmerge::numeric_option(p); field && info.default_of(p).is_null())
      o.*field = pwmerge::find_merge_parameter(p)->default_value.get<double>();
  return o;
}
const std::vector<double> kUnitWeights(kExperts, 1.0);

Eigen::MatrixXd core_space_result(const pwmerge::MergeOptions& options, const std::vector<pwmerge::ExpertFactors>& experts) {
  const pwmerge::CoreSpace space = pwmerge::build_core_space(experts);
  return space.reconstruct_dense(pwmerge::merge_matrices(options, space.cores, kUnitWeights, "", nullptr, &space.factors));
}

void BM_NonlinearCoreSpace(benchmark::State& state, const std::string& method) {
  const auto experts = make_bank(1536, 1536);
  const pwmerge::MergeOptions options = default_options(method);
  for (auto _ : state) benchmark::DoNotOptimize(core_space_result(options, experts).data());
}

void BM_NonlinearWeightSpace(benchmark::State& state, const std::string& method) {
  const auto experts = make_bank(1536, 1536);
  const pwmerge::MergeOptions options = default_options(method, pwmerge::MergeSpace::kWeight);
  Eigen::MatrixXd result;
  for (auto _ : state) {
    std::vector<Eigen::MatrixXd> dense;
    for (const auto& e : experts) dense.push_back(e.b * e.a);
    result = pwmerge::merge_matrices(options, dense, kUnitWeights);
    benchmark::DoNotOptimize(result.data());
  }
  const Eigen::MatrixXd core = core_space_result(default_options(method), experts);
  state.counters["rel_diff_vs_core"] = (result - core).norm() / core.norm();
}

const int kRegisteredMethods = [] {
  int count = 0;
  for (const auto& m : pwmerge::merge_methods()) {
    if (!m.apply || !default_options(m.name).is_valid(kExperts, nullptr)) continue;
    const std::string name = m.name;
    benchmark::RegisterBenchmark(("BM_NonlinearCoreSpace/" + name).c_str(), [name](benchmark::State& s) { BM_NonlinearCoreSpace(s, name); })
        ->Unit(benchmark::kMillisecond);
    benchmark::RegisterBenchmark(("BM_NonlinearWeightSpace/" + name).c_str(), [name](benchmark::State& s) { BM_NonlinearWeightSpace(s, name); })
        ->Unit(benchmark::kMillisecond)
        ->Iterations(1);
    ++count;
  }
  return count;
}();

// SSR-Merge per module, 18 rank-8 experts (R = 144). Accumulation: one chunk of calibration
// tokens (as `calib reduce` streams them, kSsrChunkBytes of doubles) through Z^T = X A_c^T, G
// and Q; items/s is tokens per second, so a module's reduce time is its tokens / that rate.
// Solve: R = Q_bar G_bar^-1 by Cholesky and the merged factor B_c R (m x 144).
extern "C" void openblas_set_num_threads(int);

void BM_SsrAccumulate(benchmark::State& state) {
  openblas_set_num_threads(1);  // one compiler worker
  const Eigen::Index n = state.range(0);
  const Eigen::Index rows = static_cast<Eigen::Index>(pwmerge::kSsrChunkBytes / (sizeof(double) * static_cast<std::size_t>(n)));
  pwmerge::SsrAccumulator acc(0.01 * random_matrix(kExperts * kRank, n, 3), std::vector<Eigen::Index>(kExperts, kRank));
  const pwmerge::RowMatrixXd chunk = random_matrix(rows, n, 4);
  std::size_t block = 0;
  for (auto _ : state) {
    acc.add(block, chunk);
    block = (block + 1) % kExperts;
  }
  benchmark::DoNotOptimize(acc.stats().g.data());
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations()) * rows);
  state.counters["chunk_tokens"] = static_cast<double>(rows);
}
BENCHMARK(BM_SsrAccumulate)->ArgName("n")->Arg(1536)->Arg(2048)->Arg(6144)->Arg(8192)->Unit(benchmark::kMillisecond);

void BM_SsrSolve(benchmark::State& state) {
  openblas_set_num_threads(1);
  const Eigen::Index m = state.range(0), n = 1536, r = kExperts * kRank;
  pwmerge::SsrAccumulator acc(0.01 * random_matrix(r, n, 5), std::vector<Eigen::Index>(kExperts, kRank));
  for (int k = 0; k < kExperts; ++k) acc.add(static_cast<std::size_t>(k), random_matrix(200, n, 6 + static_cast<std::uint64_t>(k)));
  const Eigen::MatrixXd b_c = 0.01 * random_matrix(m, r, 30);
  for (auto _ : state) {
    const Eigen::MatrixXd router = pwmerge::ssr_router(acc.stats(), 1e-4, "bench");
    Eigen::MatrixXd b = b_c * router;
    benchmark::DoNotOptimize(b.data());
  }
}
BENCHMARK(BM_SsrSolve)->ArgName("m")->Arg(1536)->Arg(2048)->Arg(6144)->Unit(benchmark::kMillisecond);

BENCHMARK_MAIN();
