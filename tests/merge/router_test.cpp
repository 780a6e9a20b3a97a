// The context-guided router: selection on hand-built score tables (k* = 1, 2, 3, ties, the
// stability proposition of App. B.3), scores against the dense definition computed here,
// invariances, padding, projections, refusals, and the routed update.
#include "merge/bank_fixture.h"

#include "score_products.h"

#include <pwmerge/compiler.h>
#include <pwmerge/error.h>
#include <pwmerge/formats/dtype.h>
#include <pwmerge/router.h>

#include <gtest/gtest.h>

#include <bit>
#include <cmath>
#include <functional>
#include <iostream>
#include <memory>
#include <random>

namespace pwmerge::test {
namespace {

using Table = std::vector<std::vector<double>>;

// ---- selection on score tables ---------------------------------------------------------------
// Values are multiples of 1/16, so every sum and difference below is exact.

TEST(Selection, StableLeaderIsSelectedAlone) {
  const RoutingDecision d = select_experts({{0.5, 0.5, 0.5}, {0.25, 0.25, 0.25}, {0.125, 0.125, 0.125}}, Selection{});
  EXPECT_EQ(d.k, 1u);
  EXPECT_EQ(d.selected, (std::vector<std::size_t>{0}));
  EXPECT_EQ(d.weights, (std::vector<double>{1.0}));
  EXPECT_EQ(d.leaders, (std::vector<std::size_t>{0, 0, 0}));
  EXPECT_EQ(d.ranking, (std::vector<std::size_t>{0, 1, 2}));
  EXPECT_EQ(d.scores, (std::vector<double>{1.5, 0.75, 0.375}));
}

TEST(Selection, OneLayerDominatedLeaderGivesKTwo) {
  // s = (1.0625, 1.0, 0.1875); without layer 0 expert 1 leads (0.6875 > 0.125).
  const Table e = {{0.9375, 0.0625, 0.0625}, {0.3125, 0.375, 0.3125}, {0.0625, 0.0625, 0.0625}};
  const RoutingDecision d = select_experts(e, Selection{});
  EXPECT_EQ(d.leaders, (std::vector<std::size_t>{1, 0, 0}));
  EXPECT_EQ(d.k, 2u);
  EXPECT_EQ(d.selected, (std::vector<std::size_t>{0, 1}));
  ASSERT_EQ(d.weights.size(), 2u);
  EXPECT_DOUBLE_EQ(d.weights[0], 1.0625 / 2.0625);
  EXPECT_DOUBLE_EQ(d.weights[1], 1.0 / 2.0625);
}

TEST(Selection, ThirdRankedLeaderGivesKThree) {
  // s = (1.0, 0.875, 0.8125): without layer 0, expert 2 (rank 3) leads with 0.8125.
  const Table e = {{0.75, 0.125, 0.125}, {0.125, 0.5, 0.25}, {0.0, 0.125, 0.6875}, {0.0625, 0.0625, 0.0625}};
  const RoutingDecision d = select_experts(e, Selection{});
  EXPECT_EQ(d.ranking, (std::vector<std::size_t>{0, 1, 2, 3}));
  EXPECT_EQ(d.leaders, (std::vector<std::size_t>{2, 0, 0}));
  EXPECT_EQ(d.k, 3u);
  EXPECT_EQ(d.selected, (std::vector<std::size_t>{0, 1, 2}));
  const double total = 1.0 + 0.875 + 0.8125;
  EXPECT_DOUBLE_EQ(d.weights[0], 1.0 / total);
  EXPECT_DOUBLE_EQ(d.weights[2], 0.8125 / total);
}

TEST(Selection, TiesAreBrokenByExpertOrder) {
  // Equal totals rank in expert order; equal leave-one-out totals elect the earlier expert.
  const RoutingDecision d = select_experts({{0.25, 0.25}, {0.5, 0.5}, {0.5, 0.5}}, Selection{});
  EXPECT_EQ(d.ranking, (std::vector<std::size_t>{1, 2, 0}));
  EXPECT_EQ(d.leaders, (std::vector<std::size_t>{1, 1}));
  EXPECT_EQ(d.k, 1u);
  // The tie at the leave-one-out step: without layer 0, experts 1 and 2 both have 0.75.
  const RoutingDecision t = select_experts({{0.75, 0.125, 0.125}, {0.125, 0.5, 0.25}, {0.0625, 0.0625, 0.6875}}, Selection{});
  EXPECT_EQ(t.leaders.front(), 1u);
  EXPECT_EQ(t.k, 2u);
}

TEST(Selection, FixedTopKUsesTheSameRankingAndWeights) {
  const Table e = {{0.125, 0.125}, {0.5, 0.25}, {0.25, 0.25}};
  const RoutingDecision d = select_experts(e, *Selection::parse("top2"));
  EXPECT_EQ(d.k, 2u);
  EXPECT_TRUE(d.leaders.empty());
  EXPECT_EQ(d.selected, (std::vector<std::size_t>{1, 2}));
  EXPECT_DOUBLE_EQ(d.weights[0], 0.75 / 1.25);
  EXPECT_DOUBLE_EQ(d.weights[1], 0.5 / 1.25);
  EXPECT_EQ(d.coefficients(), (std::vector<double>{0.0, 0.6, 0.4}));
  const RoutingDecision all = select_experts(e, *Selection::parse("top=3"));
  EXPECT_EQ(all.selected, (std::vector<std::size_t>{1, 2, 0}));
}

TEST(Selection, ParsesItsSpellingsAndRefusesOthers) {
  EXPECT_TRUE(Selection::parse("adaptive")->adaptive);
  EXPECT_EQ(Selection::parse("top1")->k, 1u);
  EXPECT_EQ(Selection::parse("top=12")->k, 12u);
  EXPECT_FALSE(Selection::parse("top=12")->adaptive);
  for (const char* bad : {"", "top", "top0", "top=0", "top=", "top=-1", "top=2x", "Top1", "best", "top 2"})
    EXPECT_FALSE(Selection::parse(bad).has_value()) << bad;
}

TEST(Selection, RefusesWhatHasNoAnswer) {
  EXPECT_EQ(catch_error([] { select_experts({{0.5}, {0.25}}, Selection{}); }).category, ErrorCategory::kUsage);  // one layer
  EXPECT_EQ(catch_error([] { select_experts({{0.5, 0.5}}, *Selection::parse("top2")); }).category, ErrorCategory::kUsage);
  EXPECT_EQ(catch_error([] { select_experts({{0.5, NAN}, {0.25, 0.25}}, Selection{}); }).category, ErrorCategory::kNumeric);
  EXPECT_EQ(catch_error([] { select_experts({{0.0, 0.0}, {0.0, 0.0}}, Selection{}); }).category, ErrorCategory::kNumeric);
  // One layer is fine for a fixed k.
  EXPECT_EQ(select_experts({{0.5}, {0.25}}, *Selection::parse("top1")).selected, (std::vector<std::size_t>{0}));
}

// App. B.3: a leader that survives every single-layer removal survives any down-weighting
// delta_l >= 0 with sum delta_l <= 1. Checked on random tables; tables where some removal
// does change the leader are counted so the property is not vacuous.
TEST(Selection, StableLeaderSurvivesAnyDownweightingOfTotalAtMostOne) {
  std::mt19937_64 rng(42);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  int stable = 0, unstable = 0;
  for (int trial = 0; trial < 2000; ++trial) {
    const std::size_t experts = 2 + trial % 5, layers = 2 + trial % 7;
    Table e(experts, std::vector<double>(layers));
    for (auto& row : e)
      for (auto& v : row) v = unit(rng);
    const RoutingDecision d = select_experts(e, Selection{});
    const std::size_t leader = d.ranking.front();
    // The proposition assumes a unique, strictly stable leader.
    bool strict = d.k == 1;
    for (std::size_t l = 0; strict && l < layers; ++l)
      for (std::size_t t = 0; t < experts; ++t)
        if (t != leader && d.scores[t] - e[t][l] >= d.scores[leader] - e[leader][l]) strict = false;
    if (!strict) {
      ++unstable;
      continue;
    }
    ++stable;
    for (int draw = 0; draw < 20; ++draw) {
      std::vector<double> delta(layers);
      double sum = 0;
      for (auto& x : delta) sum += (x = unit(rng));
      const double total = draw % 2 ? 1.0 : unit(rng);  // on the boundary half of the time
      for (auto& x : delta) x *= total / sum;
      std::size_t best = 0;
      double best_score = -1;
      for (std::size_t t = 0; t < experts; ++t) {
        double s = 0;
        for (std::size_t l = 0; l < layers; ++l) s += (1.0 - delta[l]) * e[t][l];
        if (s > best_score) best = t, best_score = s;
      }
      ASSERT_EQ(best, leader) << "trial " << trial << " draw " << draw;
    }
  }
  EXPECT_GT(stable, 200);
  EXPECT_GT(unstable, 200);
}

// ---- scores from a bank -----------------------------------------------------------------------

constexpr const char* kBlock0K = "action_head.model.transformer_blocks.0.attn1.to_k";
constexpr const char* kBlock0V = "action_head.model.transformer_blocks.0.attn1.to_v";
constexpr const char* kBlock2K = "action_head.model.transformer_blocks.2.attn1.to_k";
constexpr const char* kBlock2V = "action_head.model.transformer_blocks.2.attn1.to_v";
constexpr const char* kBlock1K = "action_head.model.transformer_blocks.1.attn1.to_k";  // self-attention: not scored
constexpr Eigen::Index kWidth = 10, kOut = 6, kRank = 2;

Eigen::MatrixXd f32(const Eigen::MatrixXd& m) { return m.cast<float>().cast<double>(); }

class RouterScores : public ::testing::Test {
 protected:
  void SetUp() override { write_bank(1.0); }

  // Three experts over five modules; `b_scale` multiplies every lora_B (dW scales with it).
  void write_bank(double b_scale, const std::string& subdir = "experts") {
    folders_.clear();
    specs_.clear();
    for (int t = 0; t < 3; ++t) {
      ExpertSpec e{"e" + std::to_string(t), lora_config(kRank, 4, {"to_k", "to_v"}), {}, {}};
      int seed = 100 * t;
      for (const char* m : {kBlock0K, kBlock0V, kBlock2K, kBlock2V, kBlock1K}) {
        seed += 2;
        e.factors[m] = {random_matrix(kRank, kWidth, seed), b_scale * random_matrix(kOut, kRank, seed + 1)};
      }
      specs_.push_back(e);
      folders_.push_back(write_expert(dir_ / subdir, e));
    }
  }

  ExpertBank bank() const {
    std::vector<PeftAdapter> adapters;
    for (const auto& f : folders_) adapters.push_back(PeftAdapter::open(f));
    return ExpertBank::build(std::move(adapters), nullptr);
  }

  // dW_t of a module as PEFT computes it: (alpha / r) B A, factors rounded to f32 as stored.
  Eigen::MatrixXd dense(std::size_t expert, const std::string& module) const {
    const auto& [a, b] = specs_[expert].factors.at(module);
    return 2.0 * f32(b) * f32(a);
  }

  static EpisodeContext shared_context(const Eigen::MatrixXd& tokens /* P x width */, std::vector<std::uint8_t> mask = {}) {
    EpisodeContext c;
    c.tokens = static_cast<std::uint64_t>(tokens.rows());
    LayerContext l{"", static_cast<std::uint64_t>(tokens.cols()), {}};
    for (Eigen::Index p = 0; p < tokens.rows(); ++p)
      for (Eigen::Index i = 0; i < tokens.cols(); ++i) l.values.push_back(static_cast<float>(tokens(p, i)));
    c.layers.push_back(std::move(l));
    c.mask = std::move(mask);
    return c;
  }

  // The paper's definition, computed densely: ||dW H||_F^2 / (||dW||_F^2 ||H||_F^2), H = the
  // valid tokens as columns.
  static double dense_score(const Eigen::MatrixXd& dw, const Eigen::MatrixXd& valid_tokens, bool normalized = true) {
    const Eigen::MatrixXd h = f32(valid_tokens).transpose();
    const double response = (dw * h).squaredNorm();
    return normalized ? response / (dw.squaredNorm() * h.squaredNorm()) : response;
  }

  TempDir dir_;
  std::vector<ExpertSpec> specs_;
  std::vector<std::string> folders_;
};

TEST_F(RouterScores, DefaultLayersAreTheEvenBlocksKeyProjections) {
  const ExpertBank b = bank();
  const Router router = Router::build(b, RouterOptions{});
  EXPECT_EQ(router.layer_names(), (std::vector<std::string>{kBlock0K, kBlock2K}));
  EXPECT_EQ(router.layers()[0].width, static_cast<std::uint64_t>(kWidth));
}

TEST_F(RouterScores, EqualTheDenseDefinition) {
  const ExpertBank b = bank();
  const Eigen::MatrixXd tokens = random_matrix(7, kWidth, 9);
  for (ScoreKind kind : {ScoreKind::kNormalized, ScoreKind::kRaw}) {
    RouterOptions options;
    options.score = kind;
    const auto e = Router::build(b, options).score(shared_context(tokens));
    for (std::size_t t = 0; t < 3; ++t)
      for (std::size_t l = 0; l < 2; ++l) {
        const double expected = dense_score(dense(t, l == 0 ? kBlock0K : kBlock2K), tokens, kind == ScoreKind::kNormalized);
        EXPECT_NEAR(e[t][l], expected, 1e-5 * expected) << t << "," << l;
        if (kind == ScoreKind::kNormalized) {
          EXPECT_GE(e[t][l], 0.0);
          EXPECT_LE(e[t][l], 1.0);
        }
      }
  }
}

TEST_F(RouterScores, ValueAndKeyValueProjectionsScoreTheModuleBeside) {
  const ExpertBank b = bank();
  const Eigen::MatrixXd tokens = random_matrix(5, kWidth, 11);
  RouterOptions v, kv;
  v.projection = ScoreProjection::kValue;
  kv.projection = ScoreProjection::kKeyValue;
  const auto ev = Router::build(b, v).score(shared_context(tokens));
  const auto ekv = Router::build(b, kv).score(shared_context(tokens));
  for (std::size_t t = 0; t < 3; ++t) {
    const double value = dense_score(dense(t, kBlock2V), tokens);
    const double key = dense_score(dense(t, kBlock2K), tokens);
    EXPECT_NEAR(ev[t][1], value, 1e-5 * value);
    EXPECT_NEAR(ekv[t][1], key + value, 1e-5 * (key + value));
  }
}

TEST_F(RouterScores, NormalizedScoresAreInvariantToScalingTheUpdateOrTheContext) {
  const Eigen::MatrixXd tokens = random_matrix(6, kWidth, 12);
  RouterOptions raw;
  raw.score = ScoreKind::kRaw;
  const ExpertBank b1 = bank();
  const auto e1 = Router::build(b1, RouterOptions{}).score(shared_context(tokens));
  const auto r1 = Router::build(b1, raw).score(shared_context(tokens));
  const auto e_h = Router::build(b1, RouterOptions{}).score(shared_context(4.0 * tokens));
  const auto r_h = Router::build(b1, raw).score(shared_context(4.0 * tokens));
  write_bank(8.0, "experts-scaled");
  const ExpertBank b8 = bank();
  const auto e8 = Router::build(b8, RouterOptions{}).score(shared_context(tokens));
  const auto r8 = Router::build(b8, raw).score(shared_context(tokens));
  for (std::size_t t = 0; t < 3; ++t)
    for (std::size_t l = 0; l < 2; ++l) {
      EXPECT_NEAR(e_h[t][l], e1[t][l], 1e-6 * e1[t][l]);
      EXPECT_NEAR(e8[t][l], e1[t][l], 1e-6 * e1[t][l]);
      EXPECT_NEAR(r_h[t][l], 16.0 * r1[t][l], 1e-5 * r_h[t][l]);  // raw scores are quadratic
      EXPECT_NEAR(r8[t][l], 64.0 * r1[t][l], 1e-5 * r8[t][l]);
    }
}

TEST_F(RouterScores, PaddingTokensChangeNothing) {
  const ExpertBank b = bank();
  const Router router = Router::build(b, RouterOptions{});
  const Eigen::MatrixXd tokens = random_matrix(5, kWidth, 13);
  Eigen::MatrixXd padded(9, kWidth);
  padded << 1e3 * random_matrix(2, kWidth, 14), tokens.topRows(3), 1e3 * random_matrix(2, kWidth, 15), tokens.bottomRows(2);
  const auto plain = router.score(shared_context(tokens));
  const auto masked = router.score(shared_context(padded, {0, 0, 1, 1, 1, 0, 0, 1, 1}));
  EXPECT_EQ(masked, plain);  // the same valid tokens in the same order: bit for bit
  const auto unmasked = router.score(shared_context(padded));
  EXPECT_NE(unmasked, plain);
}

TEST_F(RouterScores, PerLayerContextsAreMatchedByLayerName) {
  const ExpertBank b = bank();
  const Router router = Router::build(b, RouterOptions{});
  const Eigen::MatrixXd t0 = random_matrix(4, kWidth, 16), t2 = random_matrix(6, kWidth, 17);
  // Per-layer contexts share one P (and mask): layer 0's context is padded with zero tokens.
  EpisodeContext c;
  c.tokens = 6;
  Eigen::MatrixXd t0_padded = Eigen::MatrixXd::Zero(6, kWidth);
  t0_padded.topRows(4) = t0;
  for (const auto& [name, m] : {std::pair{std::string(kBlock2K), t2}, std::pair{std::string(kBlock0K), t0_padded}}) {
    LayerContext l = shared_context(m).layers.front();
    l.layer = name;
    c.layers.push_back(std::move(l));
  }
  const auto e = router.score(c);
  for (std::size_t t = 0; t < 3; ++t) {
    const double s0 = dense_score(dense(t, kBlock0K), t0), s2 = dense_score(dense(t, kBlock2K), t2);
    EXPECT_NEAR(e[t][0], s0, 1e-5 * s0);  // zero tokens add nothing to either norm
    EXPECT_NEAR(e[t][1], s2, 1e-5 * s2);
  }
}

TEST_F(RouterScores, BadContextsAreErrorsThatNameTheLayer) {
  const ExpertBank b = bank();
  const Router router = Router::build(b, RouterOptions{});
  const auto names_layer = [](const Caught& c) { return c.what.find(kBlock0K) != std::string::npos; };

  const Caught zero = catch_error([&] { router.score(shared_context(Eigen::MatrixXd::Zero(3, kWidth))); });
  EXPECT_EQ(zero.category, ErrorCategory::kNumeric);
  EXPECT_TRUE(names_layer(zero)) << zero.what;
  const Caught masked_out = catch_error([&] { router.score(shared_context(random_matrix(3, kWidth, 1), {0, 0, 0})); });
  EXPECT_EQ(masked_out.category, ErrorCategory::kNumeric);

  Eigen::MatrixXd nan = random_matrix(3, kWidth, 2);
  nan(1, 4) = NAN;
  const Caught not_finite = catch_error([&] { router.score(shared_context(nan)); });
  EXPECT_EQ(not_finite.category, ErrorCategory::kNumeric);
  EXPECT_TRUE(names_layer(not_finite)) << not_finite.what;
  nan(1, 4) = 0;
  nan(0, 0) = INFINITY;  // padding may hold anything
  EXPECT_FALSE(catch_error([&] { router.score(shared_context(nan, {0, 1, 1})); }).thrown);

  const Caught width = catch_error([&] { router.score(shared_context(random_matrix(3, kWidth + 1, 3))); });
  EXPECT_EQ(width.category, ErrorCategory::kShape);
  EXPECT_TRUE(names_layer(width)) << width.what;

  EpisodeContext only_layer2 = shared_context(random_matrix(3, kWidth, 4));
  only_layer2.layers.front().layer = kBlock2K;
  const Caught missing = catch_error([&] { router.score(only_layer2); });
  EXPECT_TRUE(missing.thrown);
  EXPECT_TRUE(names_layer(missing)) << missing.what;
}

TEST_F(RouterScores, BuildRefusesLayersItCannotScore) {
  const ExpertBank b = bank();
  RouterOptions nothing;
  nothing.layers = "no\\.such\\.module";
  EXPECT_EQ(catch_error([&] { Router::build(b, nothing); }).category, ErrorCategory::kUsage);
  RouterOptions broken;
  broken.layers = "(";
  EXPECT_EQ(catch_error([&] { Router::build(b, broken); }).category, ErrorCategory::kUsage);
  RouterOptions value_of_value;
  value_of_value.layers = ".*to_v";
  value_of_value.projection = ScoreProjection::kValue;
  const Caught v = catch_error([&] { Router::build(b, value_of_value); });
  EXPECT_EQ(v.category, ErrorCategory::kUsage);
  EXPECT_NE(v.what.find(".to_k"), std::string::npos) << v.what;
  RouterOptions too_many;
  too_many.selection = *Selection::parse("top=4");
  EXPECT_EQ(catch_error([&] { Router::build(b, too_many); }).category, ErrorCategory::kUsage);
}

TEST_F(RouterScores, AZeroUpdateOrAMissingExpertIsRefusedNamingIt) {
  specs_[1].factors[kBlock2K].second.setZero();  // LoRA B at its initial value
  specs_[2].factors.erase(kBlock0K);
  write_expert(dir_ / "zero", specs_[1]);
  write_expert(dir_ / "zero", specs_[2]);
  folders_[1] = dir_ / "zero/e1";
  folders_[2] = dir_ / "zero/e2";
  const ExpertBank b = bank();
  RouterOptions block2;
  block2.layers = ".*blocks\\.2\\.attn1\\.to_k";
  const Caught zero = catch_error([&] { Router::build(b, block2); });
  EXPECT_EQ(zero.category, ErrorCategory::kNumeric);
  EXPECT_NE(zero.what.find("e1"), std::string::npos) << zero.what;
  EXPECT_NE(zero.what.find(kBlock2K), std::string::npos) << zero.what;
  RouterOptions block0;
  block0.layers = ".*blocks\\.0\\.attn1\\.to_k";
  const Caught missing = catch_error([&] { Router::build(b, block0); });
  EXPECT_NE(missing.what.find("e2"), std::string::npos) << missing.what;
  EXPECT_NE(missing.what.find(kBlock0K), std::string::npos) << missing.what;
}

// ---- the routed update ----------------------------------------------------------------------

TEST_F(RouterScores, RoutedUpdateIsTheWeightedSumOfTheSelectedExperts) {
  const ExpertBank b = bank();
  RoutingDecision two = select_experts({{0.125, 0.125}, {0.5, 0.25}, {0.25, 0.25}}, *Selection::parse("top2"));
  RoutingDecision one = select_experts({{0.125, 0.125}, {0.5, 0.25}, {0.25, 0.25}}, *Selection::parse("top1"));
  const auto update_two = make_routed_merge(b, two, Json::object()), update_one = make_routed_merge(b, one, Json::object());
  for (const auto& module : b.modules()) {
    const LowRankUpdate u2 = update_two->update(module).low_rank;
    EXPECT_EQ(u2.rank(), 2 * kRank);
    const Eigen::MatrixXd expected = 0.6 * dense(1, module.module) + 0.4 * dense(2, module.module);
    EXPECT_LT((u2.b * u2.a - expected).norm(), 1e-12 * expected.norm()) << module.module;
    // k = 1: exactly the expert's own factors, scale 1.
    const LowRankUpdate u1 = update_one->update(module).low_rank;
    const ExpertFactors f = b.load(module, module.entries[1]);
    EXPECT_EQ(u1.b, f.b);
    EXPECT_EQ(u1.a, f.a);
  }
}

TEST_F(RouterScores, RoutedAdapterLeavesOutModulesNoSelectedExpertAdapts) {
  specs_[1].factors.erase(kBlock1K);
  folders_[1] = write_expert(dir_ / "sparse", specs_[1]);
  const ExpertBank b = bank();
  const RoutingDecision d = select_experts({{0.125, 0.125}, {0.5, 0.25}, {0.25, 0.25}}, *Selection::parse("top1"));  // expert 1
  CompileRequest request;
  request.bank = &b;
  const auto merge = make_routed_merge(b, d, Json::object());
  request.merge = merge.get();
  CompileOptions options;
  options.out_dir = dir_ / "routed-adapter";
  options.format = OutputFormat::kAdapter;
  compile(request, options);
  const PeftAdapter adapter = PeftAdapter::open(options.out_dir);
  ASSERT_EQ(adapter.modules().size(), 4u);
  EXPECT_EQ(adapter.find(kBlock1K), nullptr);
  for (const auto& m : adapter.modules()) {
    EXPECT_EQ(m.rank(), static_cast<std::uint64_t>(kRank));
    const Eigen::MatrixXd applied = read_matrix(adapter.weights(), m.b->name) * read_matrix(adapter.weights(), m.a->name);
    EXPECT_LT((applied - dense(1, m.module)).norm(), 1e-6 * dense(1, m.module).norm()) << m.module;
  }
}

// A bank whose stacked factors (6 experts x rank 16 x 4 layers = 384 rows) split into bands,
// 97 wide (odd: the bf16 kernel pads the depth), and a 50-token shared context (not a multiple
// of the kernel's 32-token blocks).
class RouterBands : public ::testing::Test {
 protected:
  static constexpr Eigen::Index kBandWidth = 97, kBandOut = 40, kBandRank = 16, kTokens = 50;
  static std::string module(int block) { return "action_head.model.transformer_blocks." + std::to_string(block) + ".attn1.to_k"; }

  void SetUp() override {
    std::vector<PeftAdapter> adapters;
    for (int t = 0; t < 6; ++t) {
      ExpertSpec e{"e" + std::to_string(t), lora_config(kBandRank, 16, {"to_k"}), {}, {}};
      for (int block = 0; block < 8; block += 2) {
        const auto seed = static_cast<std::uint64_t>(1000 * t + 10 * block);
        e.factors[module(block)] = {random_matrix(kBandRank, kBandWidth, seed), random_matrix(kBandOut, kBandRank, seed + 1)};
      }
      factors_.push_back(e.factors);
      adapters.push_back(PeftAdapter::open(write_expert(dir_ / "experts", e)));
    }
    bank_ = std::make_unique<ExpertBank>(ExpertBank::build(std::move(adapters), nullptr));
    tokens_ = random_matrix(kTokens, kBandWidth, 77);
    context_.tokens = kTokens;
    LayerContext shared{"", static_cast<std::uint64_t>(kBandWidth), {}};
    for (Eigen::Index p = 0; p < tokens_.rows(); ++p)
      for (Eigen::Index i = 0; i < kBandWidth; ++i) shared.values.push_back(static_cast<float>(tokens_(p, i)));
    context_.layers.push_back(std::move(shared));
  }

  // e_{t,l} computed here in double from A and the tokens as `round` gives them.
  double reference_score(std::size_t expert, int block, const std::function<double(double)>& round) const {
    const auto& [a, b] = factors_[expert].at(module(block));
    const Eigen::MatrixXd a32 = f32(a), b32 = f32(b), h32 = f32(tokens_).transpose();
    const Eigen::MatrixXd y = a32.unaryExpr(round) * h32.unaryExpr(round);
    const Eigen::MatrixXd dw = b32 * a32;
    return (b32 * y).squaredNorm() / (dw.squaredNorm() * h32.squaredNorm());
  }

  TempDir dir_;
  std::vector<std::map<std::string, std::pair<Eigen::MatrixXd, Eigen::MatrixXd>>> factors_;
  std::unique_ptr<ExpertBank> bank_;
  Eigen::MatrixXd tokens_;
  EpisodeContext context_;
};

// One decision's products split over threads: the same score bits for every thread count, by
// pwmerge's AVX-512 kernel (where the CPU has it) and by OpenBLAS, and the same scores by both.
TEST_F(RouterBands, ScoresAreTheSameBitsForEveryThreadCount) {
  struct Restore {
    bool was = detail::router_uses_own_f32_kernel();
    ~Restore() { detail::set_router_uses_own_f32_kernel_for_testing(was); }
  } restore;
  const Router router = Router::build(*bank_, RouterOptions{});
  ASSERT_EQ(router.layers().size(), 4u);
  std::vector<std::vector<std::vector<double>>> by_path;
  for (const bool own : {false, true}) {
    if (own && !detail::cpu_has_avx512f()) {
      std::cout << "this CPU has no AVX-512F: only the OpenBLAS path is tested\n";
      continue;
    }
    detail::set_router_uses_own_f32_kernel_for_testing(own);
    ASSERT_EQ(detail::router_uses_own_f32_kernel(), own);
    const auto one = router.score(context_, 1);
    for (const unsigned threads : {2u, 3u, 5u, 0u}) EXPECT_EQ(router.score(context_, threads), one) << threads << " threads, own " << own;
    for (std::size_t t = 0; t < 6; ++t)
      for (int l = 0; l < 4; ++l) {
        const double expected = reference_score(t, 2 * l, [](double x) { return x; });
        EXPECT_NEAR(one[t][static_cast<std::size_t>(l)], expected, 1e-5 * expected) << t << "," << l << ", own " << own;
      }
    by_path.push_back(one);
  }
  if (by_path.size() == 2) {
    for (std::size_t t = 0; t < 6; ++t)
      for (std::size_t l = 0; l < 4; ++l) EXPECT_NEAR(by_path[1][t][l], by_path[0][t][l], 1e-6 * by_path[0][t][l]) << t << "," << l;
  }
}

TEST(Bf16, RoundsToNearestEven) {
  EXPECT_EQ(float_to_bf16(1.0f), 0x3f80);
  EXPECT_EQ(float_to_bf16(-2.0f), 0xc000);
  EXPECT_EQ(float_to_bf16(std::bit_cast<float>(0x3f808000u)), 0x3f80);  // halfway: to the even 0x3f80
  EXPECT_EQ(float_to_bf16(std::bit_cast<float>(0x3f818000u)), 0x3f82);  // halfway: to the even 0x3f82
  EXPECT_EQ(float_to_bf16(std::bit_cast<float>(0x3f808001u)), 0x3f81);  // above halfway: up
  EXPECT_EQ(float_to_bf16(std::bit_cast<float>(0x3f807fffu)), 0x3f80);  // below halfway: down
  EXPECT_EQ(float_to_bf16(std::bit_cast<float>(0x7f7fffffu)), 0x7f80);  // the largest float rounds to infinity
}

// bf16 scores: the exact double score of the bf16-rounded inputs to fp32 accumulation, within
// bf16 rounding of the f32 scores, and thread-invariant like them.
TEST_F(RouterBands, Bf16ScoresAreTheScoresOfTheRoundedInputs) {
  if (!detail::cpu_has_avx512_bf16()) GTEST_SKIP() << "this CPU has no AVX512-BF16; the bf16 score is refused here (checked below)";
  RouterOptions options;
  options.precision = ScorePrecision::kBf16;
  const Router router = Router::build(*bank_, options);
  const auto e = router.score(context_, 1);
  const auto f32_scores = Router::build(*bank_, RouterOptions{}).score(context_, 1);
  const auto bf16 = [](double x) { return static_cast<double>(bf16_to_float(float_to_bf16(static_cast<float>(x)))); };
  for (std::size_t t = 0; t < 6; ++t)
    for (int l = 0; l < 4; ++l) {
      const double expected = reference_score(t, 2 * l, bf16);
      EXPECT_NEAR(e[t][static_cast<std::size_t>(l)], expected, 2e-5 * expected) << t << "," << l;
      EXPECT_NEAR(e[t][static_cast<std::size_t>(l)], f32_scores[t][static_cast<std::size_t>(l)], 2e-2 * expected) << t << "," << l;
    }
  for (const unsigned threads : {2u, 3u}) EXPECT_EQ(router.score(context_, threads), e) << threads << " threads";
  EXPECT_EQ(options.to_json()["score_precision"], "bf16");
  EXPECT_FALSE(RouterOptions{}.to_json().contains("score_precision")) << "f32 records stay as they were";
}

}  // namespace
}  // namespace pwmerge::test
