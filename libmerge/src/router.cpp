#include <pwmerge/router.h>

#include <pwmerge/cancel.h>
#include <pwmerge/error.h>
#include <pwmerge/formats/pattern.h>

#include "score_products.h"
#include "finite.h"
#include "gemm.h"
#include "thread_pool.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <future>
#include <map>
#include <numeric>
#include <thread>

namespace pwmerge {
namespace {

bool ends_with(std::string_view s, std::string_view suffix) {
  return s.size() >= suffix.size() && s.substr(s.size() - suffix.size()) == suffix;
}

const char* projection_name(ScoreProjection p) {
  switch (p) {
    case ScoreProjection::kKey: return "k";
    case ScoreProjection::kValue: return "v";
    case ScoreProjection::kKeyValue: return "kv";
  }
  return "?";
}

// The modules scored on a layer: the matched module itself, or the value projection beside
// a key projection (attn.to_k -> attn.to_v, which reads the same input).
std::vector<std::string> scored_modules(const std::string& layer, ScoreProjection projection) {
  if (projection == ScoreProjection::kKey) return {layer};
  if (!ends_with(layer, ".to_k"))
    throw_error(ErrorCategory::kUsage, "",
                "--proj " + std::string(projection_name(projection)) + " needs key projections (modules ending in .to_k) as scoring layers, but --layers matched " + layer);
  const std::string value = layer.substr(0, layer.size() - 2) + "_v";
  if (projection == ScoreProjection::kValue) return {value};
  return {layer, value};
}

// The valid tokens of a context as the columns of a width x N matrix, and ||H||_F^2.
struct ValidTokens {
  Eigen::MatrixXf h;
  double norm2 = 0.0;
};

ValidTokens valid_tokens(const LayerContext& context, std::uint64_t tokens, const std::vector<std::uint8_t>& mask,
                         const std::string& layer) {
  const auto width = static_cast<Eigen::Index>(context.width);
  // Row-major [P, width] is column-major width x P: tokens are already columns.
  const Eigen::Map<const Eigen::MatrixXf> all(context.data().data(), width, static_cast<Eigen::Index>(tokens));
  ValidTokens out;
  if (mask.empty()) {
    out.h = all;
  } else {
    const auto valid = static_cast<Eigen::Index>(std::count_if(mask.begin(), mask.end(), [](std::uint8_t m) { return m != 0; }));
    out.h.resize(width, valid);
    Eigen::Index at = 0;
    for (Eigen::Index p = 0; p < all.cols(); ++p)
      if (mask[static_cast<std::size_t>(p)] != 0) out.h.col(at++) = all.col(p);
  }
  if (!detail::all_finite(std::span<const float>(out.h.data(), static_cast<std::size_t>(out.h.size()))))
    for (Eigen::Index p = 0; p < out.h.cols(); ++p)
      for (Eigen::Index i = 0; i < width; ++i)
        if (!std::isfinite(out.h(i, p)))
          throw_error(ErrorCategory::kNumeric, "", "context for scoring layer " + layer + " holds a non-finite value at valid token " +
                                                       std::to_string(p) + ", element " + std::to_string(i));
  // Vectorised (several partial sums in a fixed order: the same bits every time); a single
  // running sum was a third of a bf16 decision.
  out.norm2 = out.h.cast<double>().squaredNorm();
  if (out.norm2 == 0.0)
    throw_error(ErrorCategory::kNumeric, "", "context for scoring layer " + layer + " has no valid nonzero token (" +
                                                 std::to_string(out.h.cols()) + " valid tokens): its score would be 0/0");
  return out;
}

}  // namespace

// ---- Selection ------------------------------------------------------------------------------

std::optional<Selection> Selection::parse(const std::string& text) {
  if (text == "adaptive") return Selection{true, 1};
  std::string_view digits;
  if (text.rfind("top=", 0) == 0) digits = std::string_view(text).substr(4);
  else if (text.rfind("top", 0) == 0) digits = std::string_view(text).substr(3);
  else return std::nullopt;
  std::size_t k = 0;
  const auto [end, ec] = std::from_chars(digits.data(), digits.data() + digits.size(), k);
  if (digits.empty() || ec != std::errc() || end != digits.data() + digits.size() || k == 0) return std::nullopt;
  return Selection{false, k};
}

std::string Selection::name() const { return adaptive ? "adaptive" : "top=" + std::to_string(k); }

bool RouterOptions::is_valid(std::size_t expert_count, std::string* error) const {
  auto fail = [&](const std::string& text) {
    if (error) *error = text;
    return false;
  };
  if (layers.empty()) return fail("--layers is empty: give a regular expression over module names");
  if (precision == ScorePrecision::kBf16 && !detail::cpu_has_avx512_bf16())
    return fail("--score-precision bf16 needs a CPU with AVX512-BF16, and this one has none; use f32");
  if (!selection.adaptive && (selection.k == 0 || selection.k > expert_count))
    return fail("--select " + selection.name() + " needs 1 <= k <= the number of experts (" + std::to_string(expert_count) + ")");
  return true;
}

Json RouterOptions::to_json() const {
  Json j = {{"layers", layers},
          {"score", score == ScoreKind::kNormalized ? "normalized" : "raw"},
          {"proj", projection_name(projection)},
          {"select", selection.name()}};
  if (precision == ScorePrecision::kBf16) j["score_precision"] = "bf16";  // absent: f32, as before the option
  return j;
}

std::vector<double> RoutingDecision::coefficients() const {
  std::vector<double> out(scores.size(), 0.0);
  for (std::size_t i = 0; i < selected.size(); ++i) out[selected[i]] = weights[i];
  return out;
}

Json RoutingDecision::to_json(const std::vector<std::string>& names) const {
  const auto named = [&names](const std::vector<std::size_t>& indices) {
    Json out = Json::array();
    for (std::size_t i : indices) out.push_back(names[i]);
    return out;
  };
  return {{"k", k},
          {"selected", named(selected)},
          {"weights", weights},
          {"scores", scores},
          {"ranking", named(ranking)},
          {"leaders", leaders.empty() ? Json(nullptr) : named(leaders)},
          {"layer_scores", layer_scores}};
}

RoutingDecision select_experts(std::vector<std::vector<double>> layer_scores, const Selection& selection) {
  const std::size_t experts = layer_scores.size();
  if (experts == 0) throw_error(ErrorCategory::kUsage, "", "routing needs at least one expert");
  const std::size_t layers = layer_scores.front().size();
  if (layers == 0) throw_error(ErrorCategory::kUsage, "", "routing needs at least one scoring layer");
  RoutingDecision d;
  d.scores.assign(experts, 0.0);
  for (std::size_t t = 0; t < experts; ++t) {
    PWM_ASSERT(layer_scores[t].size() == layers);
    for (std::size_t l = 0; l < layers; ++l) {
      if (!std::isfinite(layer_scores[t][l]))
        throw_error(ErrorCategory::kNumeric, "", "score of expert " + std::to_string(t) + " at scoring layer " + std::to_string(l) + " is not finite");
      d.scores[t] += layer_scores[t][l];
    }
  }
  d.ranking.resize(experts);
  std::iota(d.ranking.begin(), d.ranking.end(), std::size_t{0});
  std::stable_sort(d.ranking.begin(), d.ranking.end(), [&](std::size_t a, std::size_t b) { return d.scores[a] > d.scores[b]; });

  if (selection.adaptive) {
    if (layers < 2)
      throw_error(ErrorCategory::kUsage, "", "adaptive selection leaves one scoring layer out at a time and needs at least 2 layers, got " +
                                                 std::to_string(layers) + "; use --select top1");
    std::vector<std::size_t> rank_of(experts);
    for (std::size_t r = 0; r < experts; ++r) rank_of[d.ranking[r]] = r;
    d.k = 0;
    for (std::size_t l = 0; l < layers; ++l) {
      std::size_t leader = 0;
      for (std::size_t t = 1; t < experts; ++t)
        if (d.scores[t] - layer_scores[t][l] > d.scores[leader] - layer_scores[leader][l]) leader = t;
      d.leaders.push_back(leader);
      d.k = std::max(d.k, rank_of[leader] + 1);
    }
  } else {
    if (selection.k == 0 || selection.k > experts)
      throw_error(ErrorCategory::kUsage, "", "top-k selection with k = " + std::to_string(selection.k) + " needs 1 <= k <= " + std::to_string(experts));
    d.k = selection.k;
  }
  d.selected.assign(d.ranking.begin(), d.ranking.begin() + static_cast<std::ptrdiff_t>(d.k));
  double total = 0.0;
  for (std::size_t t : d.selected) total += d.scores[t];
  if (!(total > 0.0))
    throw_error(ErrorCategory::kNumeric, "", "the selected experts' scores sum to " + std::to_string(total) +
                                                 ": the context does not excite any selected expert's update, so no weights can be formed");
  for (std::size_t t : d.selected) d.weights.push_back(d.scores[t] / total);
  d.layer_scores = std::move(layer_scores);
  return d;
}

// ---- Router ---------------------------------------------------------------------------------

Router Router::build(const ExpertBank& bank, const RouterOptions& options) {
  std::string error;
  if (!options.is_valid(bank.size(), &error)) throw_error(ErrorCategory::kUsage, "", error);
  detail::use_single_threaded_blas();
  Pattern pattern = [&] {
    try {
      return Pattern::compile(options.layers, "", "layers");
    } catch (const Error& e) {
      throw_error(ErrorCategory::kUsage, "", "layers = " + options.layers + ": " + e.detail());
    }
  }();
  std::map<std::string, const BankModule*> by_name;
  for (const auto& m : bank.modules()) by_name.emplace(m.module, &m);

  Router router;
  router.experts_ = bank.size();
  router.options_ = options;
  const auto stack_of = [&router](std::uint64_t width) {
    for (std::size_t i = 0; i < router.stacks_.size(); ++i)
      if (router.stacks_[i].width == width) return i;
    router.stacks_.push_back({width, FloatRows(0, static_cast<Eigen::Index>(width)), {}});
    return router.stacks_.size() - 1;
  };
  for (const auto& m : bank.modules()) {
    if (!pattern.full_match(m.module)) continue;
    Layer layer{m.module, m.cols, scored_modules(m.module, options.projection)};
    std::vector<ScoredModule> scored;
    for (const auto& name : layer.modules) {
      const auto it = by_name.find(name);
      if (it == by_name.end()) throw_error(ErrorCategory::kUsage, "", "scoring layer " + layer.name + " needs module " + name + ", which no expert adapts");
      const BankModule& module = *it->second;
      if (module.cols != layer.width)
        throw_error(ErrorCategory::kShape, "", "scored module " + name + " takes inputs of width " + std::to_string(module.cols) +
                                                   ", its scoring layer " + layer.name + " " + std::to_string(layer.width));
      if (module.entries.size() != bank.size()) {
        std::size_t missing = 0;
        while (missing < module.entries.size() && module.entries[missing].expert == missing) ++missing;
        throw_error(ErrorCategory::kUsage, bank.experts()[missing].folder(),
                    "expert " + bank.experts()[missing].name() + " does not adapt scoring module " + name +
                        "; every expert must adapt every scoring layer (choose others with --layers)");
      }
      ScoredModule s;
      s.stack = stack_of(module.cols);
      Stack& stack = router.stacks_[s.stack];
      s.first_row = stack.a.rows();
      std::vector<ExpertFactors> factors;
      Eigen::Index rows = 0;
      for (const auto& entry : module.entries) {
        factors.push_back(bank.load(module, entry));
        s.offsets.push_back(rows);
        rows += factors.back().a.rows();
      }
      s.offsets.push_back(rows);
      stack.a.conservativeResize(s.first_row + rows, static_cast<Eigen::Index>(module.cols));
      for (std::size_t t = 0; t < factors.size(); ++t) {
        const ExpertFactors& f = factors[t];
        stack.a.middleRows(s.first_row + s.offsets[t], f.a.rows()) = f.a.cast<float>();
        s.btb.push_back(f.b.transpose() * f.b);
        const double norm2 = (f.a * f.a.transpose()).cwiseProduct(s.btb.back()).sum();  // tr(A A^T B^T B)
        if (!(norm2 > 0.0) || !std::isfinite(norm2))
          throw_tensor_error(ErrorCategory::kNumeric, bank.experts()[t].folder(), name,
                             "expert " + bank.experts()[t].name() + " has a zero update (||dW||_F = 0) at scoring module " + name +
                                 ": its normalized score is undefined");
        s.norm2.push_back(norm2);
      }
      scored.push_back(std::move(s));
    }
    router.layers_.push_back(std::move(layer));
    router.modules_.push_back(std::move(scored));
  }
  if (router.layers_.empty()) throw_error(ErrorCategory::kUsage, "", "--layers " + options.layers + " matches no adapted module");
  if (options.precision == ScorePrecision::kBf16)
    for (Stack& stack : router.stacks_) stack.a_bf16 = detail::to_bf16_rows(stack.a);
  return router;
}

std::vector<std::string> Router::layer_names() const {
  std::vector<std::string> names;
  for (const auto& l : layers_) names.push_back(l.name);
  return names;
}

namespace {

// A H in bands of kBandRows rows, each one GEMM, shared by up to `threads` threads. The bands
// are the same whatever the thread count (a GEMM's rounding may depend on its shape, so a
// partition that followed the thread count would not give the same bits).
// 128 rows: at K = 18 (1152 rows per run of layers) bands of 64, 128 and 192 took 17.9, 16.1
// and 17.3 ms on one thread and 11.3, 10.7 and 10.6 ms on two (bench/route_bench.cpp).
constexpr Eigen::Index kBandRows = 128;

// Runs band(i) for every band i on up to `threads` threads, band i on thread i mod threads.
template <typename Band>
void for_each_band(Eigen::Index bands, unsigned threads, const Band& band) {
  const auto workers = static_cast<Eigen::Index>(std::min<std::size_t>(std::max(1u, threads), static_cast<std::size_t>(bands)));
  std::vector<std::future<void>> running;
  for (Eigen::Index w = 1; w < workers; ++w)
    running.push_back(std::async(std::launch::async, [&, w] {
      for (Eigen::Index i = w; i < bands; i += workers) band(i);
    }));
  for (Eigen::Index i = 0; i < bands; i += workers) band(i);
  for (auto& r : running) r.get();
}

Eigen::MatrixXf stacked_products(const Eigen::Ref<const Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>& a,
                                 const Eigen::MatrixXf& h, unsigned threads) {
  const Eigen::Index bands = (a.rows() + kBandRows - 1) / kBandRows;
  if (detail::router_uses_own_f32_kernel()) {
    PWM_ASSERT(a.outerStride() == a.cols());
    const detail::F32Tokens tokens = detail::to_f32_tokens(h);
    Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> y(a.rows(), h.cols());
    for_each_band(bands, threads, [&](Eigen::Index i) {
      const Eigen::Index first = i * kBandRows, count = std::min(kBandRows, a.rows() - first);
      detail::f32_products(a.data() + first * a.cols(), count, tokens, y.data() + first * h.cols());
    });
    return y;
  }
  Eigen::MatrixXf y(a.rows(), h.cols());
  for_each_band(bands, threads, [&](Eigen::Index i) {
    const Eigen::Index first = i * kBandRows, count = std::min(kBandRows, a.rows() - first);
    y.middleRows(first, count).noalias() = a.middleRows(first, count) * h;
  });
  return y;
}

// The same products from bf16 rows (to_bf16_rows of the whole stack, from row `first_row`).
Eigen::MatrixXf stacked_products_bf16(const std::vector<std::uint16_t>& a_bf16, Eigen::Index width, Eigen::Index first_row, Eigen::Index rows,
                                      const Eigen::MatrixXf& h, unsigned threads) {
  const detail::Bf16Tokens tokens = detail::to_bf16_tokens(h);
  const Eigen::Index stride = detail::bf16_padded_width(width);
  Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> y(rows, h.cols());
  for_each_band((rows + kBandRows - 1) / kBandRows, threads, [&](Eigen::Index i) {
    const Eigen::Index first = i * kBandRows, count = std::min(kBandRows, rows - first);
    detail::bf16_products(a_bf16.data() + (first_row + first) * stride, count, tokens, y.data() + first * h.cols());
  });
  return y;
}

}  // namespace

std::vector<std::vector<double>> Router::score(const EpisodeContext& context, unsigned threads) const {
  if (threads == 0) threads = std::max(1u, std::thread::hardware_concurrency());
  if (!context.mask.empty() && context.mask.size() != context.tokens)
    throw_error(ErrorCategory::kShape, "", "context mask has " + std::to_string(context.mask.size()) + " entries for " +
                                               std::to_string(context.tokens) + " tokens");
  // Each layer's context, checked against the layer.
  std::vector<const LayerContext*> contexts;
  for (const Layer& layer : layers_) {
    const LayerContext* ctx = context.find(layer.name);
    if (!ctx) throw_error(ErrorCategory::kUsage, "", "no context for scoring layer " + layer.name + " (expected a tensor context." + layer.name + " or a shared context)");
    if (ctx->width != layer.width)
      throw_error(ErrorCategory::kShape, "", "context for scoring layer " + layer.name + " has width " + std::to_string(ctx->width) +
                                                 ", the layer takes " + std::to_string(layer.width));
    PWM_ASSERT(ctx->data().size() == context.tokens * ctx->width);
    contexts.push_back(ctx);
  }
  std::vector<std::vector<double>> e(experts_, std::vector<double>(layers_.size(), 0.0));
  // A shared context is gathered and checked once for every layer.
  std::map<const LayerContext*, ValidTokens> gathered;
  for (std::size_t first = 0; first < layers_.size();) {
    // A run of consecutive layers seeing one context whose modules are consecutive rows of
    // one stack (always so for consecutive layers of one width): one product A h for all.
    const ScoredModule& head = modules_[first].front();
    std::size_t end = first + 1;
    while (end < layers_.size() && contexts[end] == contexts[first] && modules_[end].front().stack == head.stack) ++end;
    auto it = gathered.find(contexts[first]);
    if (it == gathered.end()) it = gathered.emplace(contexts[first], valid_tokens(*contexts[first], context.tokens, context.mask, layers_[first].name)).first;
    const ValidTokens& tokens = it->second;
    const ScoredModule& tail = modules_[end - 1].back();
    const Eigen::Index rows = tail.first_row + tail.offsets.back() - head.first_row;
    const Stack& stack = stacks_[head.stack];
    const Eigen::MatrixXf y = options_.precision == ScorePrecision::kBf16  // A_t h, every expert and token
                                  ? stacked_products_bf16(stack.a_bf16, stack.a.cols(), head.first_row, rows, tokens.h, threads)
                                  : stacked_products(stack.a.middleRows(head.first_row, rows), tokens.h, threads);
    // Each scored module's responses on the threads too; added into e in module order after.
    std::vector<std::pair<std::size_t, const ScoredModule*>> scored;  // (layer, module)
    for (std::size_t l = first; l < end; ++l)
      for (const ScoredModule& m : modules_[l]) scored.emplace_back(l, &m);
    std::vector<std::vector<double>> responses(scored.size(), std::vector<double>(experts_));
    for_each_band(static_cast<Eigen::Index>(scored.size()), threads, [&](Eigen::Index i) {
      const ScoredModule& m = *scored[static_cast<std::size_t>(i)].second;
      for (std::size_t t = 0; t < experts_; ++t) {
        const Eigen::MatrixXd yt = y.middleRows(m.first_row - head.first_row + m.offsets[t], m.offsets[t + 1] - m.offsets[t]).cast<double>();
        responses[static_cast<std::size_t>(i)][t] = (m.btb[t] * yt).cwiseProduct(yt).sum();  // sum_p (A h_p)^T B^T B (A h_p)
      }
    });
    for (std::size_t i = 0; i < scored.size(); ++i) {
      const auto& [l, m] = scored[i];
      for (std::size_t t = 0; t < experts_; ++t)
        e[t][l] += options_.score == ScoreKind::kNormalized ? responses[i][t] / (m->norm2[t] * tokens.norm2) : responses[i][t];
    }
    first = end;
  }
  return e;
}

std::vector<RoutingDecision> route_episodes(const Router& router, const ContextFile& file, std::vector<std::uint64_t> episodes,
                                            unsigned threads) {
  if (episodes.empty())
    for (std::uint64_t e = 0; e < file.episodes(); ++e) episodes.push_back(e);
  for (std::uint64_t e : episodes)
    if (e >= file.episodes())
      throw_error(ErrorCategory::kUsage, file.path(), "episode " + std::to_string(e) + " does not exist: the file holds " +
                                                          std::to_string(file.episodes()) + " episodes");
  // One episode: its decision takes every thread; several: one thread per decision.
  const unsigned per_decision = episodes.size() == 1 ? threads : 1;
  const auto route_one = [&](std::uint64_t e) {
    throw_if_cancelled();
    try {
      return router.route(file.episode(e), per_decision);
    } catch (const Error& error) {
      throw Error(error.category(), file.path(), error.tensor(), error.offset(), "episode " + std::to_string(e) + ": " + error.detail());
    }
  };
  if (threads == 0) threads = std::max(1u, std::thread::hardware_concurrency());
  std::vector<RoutingDecision> decisions;
  if (threads == 1 || episodes.size() == 1) {
    for (std::uint64_t e : episodes) decisions.push_back(route_one(e));
    return decisions;
  }
  detail::ThreadPool pool(std::min<unsigned>(threads, static_cast<unsigned>(episodes.size())));
  std::vector<std::future<RoutingDecision>> pending;
  for (std::uint64_t e : episodes) pending.push_back(pool.submit([&route_one, e] { return route_one(e); }));
  for (auto& f : pending) decisions.push_back(f.get());
  return decisions;
}

void check_labels(const ContextFile& file, std::size_t experts) {
  if (!file.labels()) return;
  const auto& labels = *file.labels();
  for (std::size_t e = 0; e < labels.size(); ++e)
    if (labels[e] < 0 || static_cast<std::uint64_t>(labels[e]) >= experts)
      throw_tensor_error(ErrorCategory::kFormat, file.path(), "labels",
                         "label of episode " + std::to_string(e) + " is " + std::to_string(labels[e]) + ", expected an expert index in [0, " +
                             std::to_string(experts) + ")");
}

RoutingSummary summarize_routing(const std::vector<RoutingDecision>& decisions, const std::vector<std::int64_t>& labels,
                                 std::size_t experts) {
  PWM_ASSERT(decisions.size() == labels.size());
  RoutingSummary out;
  out.episodes = decisions.size();
  out.k_histogram.assign(experts, 0);
  out.confusion.assign(experts, std::vector<std::size_t>(experts, 0));
  std::size_t top1 = 0, recalled = 0, k_sum = 0;
  for (std::size_t i = 0; i < decisions.size(); ++i) {
    const RoutingDecision& d = decisions[i];
    const auto label = static_cast<std::size_t>(labels[i]);
    PWM_ASSERT(label < experts && d.k >= 1 && d.k <= experts);
    top1 += d.ranking.front() == label;
    recalled += std::find(d.selected.begin(), d.selected.end(), label) != d.selected.end();
    k_sum += d.k;
    ++out.k_histogram[d.k - 1];
    ++out.confusion[label][d.ranking.front()];
  }
  if (out.episodes > 0) {
    const auto n = static_cast<double>(out.episodes);
    out.top1_accuracy = static_cast<double>(top1) / n;
    out.recall = static_cast<double>(recalled) / n;
    out.mean_k = static_cast<double>(k_sum) / n;
  }
  return out;
}

Json RoutingSummary::to_json() const {
  return {{"episodes", episodes}, {"top1_accuracy", top1_accuracy}, {"recall", recall},
          {"mean_k", mean_k},     {"k_histogram", k_histogram},     {"confusion", confusion}};
}

namespace {

class RoutedMerge final : public Merge {
 public:
  RoutedMerge(const ExpertBank& bank, const RoutingDecision& decision, const Json& provenance)
      : bank_(bank), coefficients_(decision.coefficients()) {
    std::vector<std::string> names;
    for (const auto& e : bank.experts()) names.push_back(e.name());
    record_ = {{"method", "context-guided"}, {"experts", names}};
    for (const auto& [key, value] : provenance.items()) record_[key] = value;
    record_["decision"] = decision.to_json(names);
  }

  ModuleUpdate update(const BankModule& module) const override {
    ModuleUpdate out;
    out.low_rank = weighted_factor_sum(bank_, module, coefficients_);
    return out;
  }
  std::uint64_t rank(const BankModule& module) const override { return weighted_factor_rank(module, coefficients_); }
  std::optional<std::vector<double>> concatenation_coefficients() const override { return coefficients_; }
  Json record() const override { return record_; }

 private:
  const ExpertBank& bank_;
  const std::vector<double> coefficients_;
  Json record_;
};

}  // namespace

std::unique_ptr<Merge> make_routed_merge(const ExpertBank& bank, const RoutingDecision& decision, const Json& provenance) {
  PWM_ASSERT(decision.scores.size() == bank.size());
  return std::make_unique<RoutedMerge>(bank, decision, provenance);
}

}  // namespace pwmerge
