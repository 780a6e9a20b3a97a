// pwmerge/router.h — the context-guided sparse merge (PolicyWeave, Sec. 2.2 and App. B).
//
// For scoring layers l (default: the key projections of GR00T N1.5's cross-attention DiT
// blocks, transformer_blocks.{0,2,..,14}.attn1.to_k) and the valid context tokens H_l:
//   e_{t,l} = ||dW_{t,l} H_l||_F^2 / (||dW_{t,l}||_F^2 ||H_l||_F^2)      (normalized, default)
//   e_{t,l} = ||dW_{t,l} H_l||_F^2                                        (raw)
//   s_t = sum_l e_{t,l};  rho = experts by descending s_t
//   t*_l = argmax_t (s_t - e_{t,l});  k* = max_l rank_rho(t*_l);  I = rho_1..rho_k*
//   gamma_t = s_t / sum_{j in I} s_j,  dW_u = sum_{t in I} gamma_t dW_{t,u} on every module u.
// Scores come from the factors only: ||dW h||^2 = (A h)^T (B^T B) (A h) and
// ||dW||_F^2 = tr(A A^T B^T B), with A (in float), B^T B and the norms cached once per bank.
// With --proj v the value projection beside each key projection (same input) is scored, with
// kv both, their scores added per layer before aggregation.
//
// Contract
//  * Ties: rho orders equal totals by expert order; argmax picks the first expert in expert
//    order among equal leave-one-out totals. Everything is deterministic.
//  * Router::build() refuses (naming the module and expert) a scoring layer some expert does
//    not adapt or adapts with a zero update, and a layer pattern that matches nothing.
//  * route() refuses, naming the layer, a missing context, a width mismatch, non-finite
//    values, and a context with no valid nonzero token: an error, never a NaN score.
//  * precision bf16 on a CPU without AVX512-BF16 is a usage error (is_valid), never a slower
//    emulation that would give other bits.
//  * Adaptive selection needs at least two scoring layers (leave-one-out of one layer leaves
//    nothing); fixed top-k needs k <= the number of experts.
#pragma once

#include <pwmerge/bank.h>
#include <pwmerge/formats/context_file.h>
#include <pwmerge/formats/json.h>
#include <pwmerge/static_merge.h>

#include <Eigen/Dense>

#include <optional>
#include <string>
#include <vector>

namespace pwmerge {

enum class ScoreKind { kNormalized, kRaw };
enum class ScoreProjection { kKey, kValue, kKeyValue };
// f32: A and the tokens in fp32, the exact score's arithmetic. bf16: both rounded to bf16 and
// the products summed in fp32 by AVX512-BF16's dot products (about twice the rate; only on CPUs
// that have it); a decision can then differ where two experts' scores are within bf16 rounding.
enum class ScorePrecision { kF32, kBf16 };

// How many experts a decision keeps: adaptive (k*) or a fixed k.
struct Selection {
  bool adaptive = true;
  std::size_t k = 1;  // fixed top-k only
  // "adaptive", "top1", "top2", "top=N" (N >= 1); nullopt for anything else.
  static std::optional<Selection> parse(const std::string& text);
  std::string name() const;
};

// The key projections of the cross-attention (even) DiT blocks of GR00T N1.5.
inline constexpr const char* kDefaultScoringLayers = R"(action_head\.model\.transformer_blocks\.[0-9]*[02468]\.attn1\.to_k)";

struct RouterOptions {
  std::string layers = kDefaultScoringLayers;  // ECMAScript regex, matched against whole module names
  ScoreKind score = ScoreKind::kNormalized;
  ScoreProjection projection = ScoreProjection::kKey;
  ScorePrecision precision = ScorePrecision::kF32;
  Selection selection;

  bool is_valid(std::size_t expert_count, std::string* error) const;
  Json to_json() const;
};

// The audit trail of one routing decision.
struct RoutingDecision {
  std::vector<std::vector<double>> layer_scores;  // e_{t,l}: [expert][layer]
  std::vector<double> scores;                     // s_t, expert order
  std::vector<std::size_t> ranking;               // rho: expert indices, best first
  std::vector<std::size_t> leaders;               // t*_l per layer (adaptive selection only)
  std::size_t k = 0;
  std::vector<std::size_t> selected;              // rho_1..rho_k
  std::vector<double> weights;                    // gamma, same order as selected

  // gamma_t per expert in expert order, 0 for experts not selected.
  std::vector<double> coefficients() const;
  // `names` are the experts in input order.
  Json to_json(const std::vector<std::string>& names) const;
};

// Selection from a score table alone (e_{t,l} given): ranking, leave-one-out leaders, k,
// weights. Throws kNumeric for a non-finite score or a zero total over the selected set, and
// kUsage for an adaptive selection over fewer than two layers or k > experts.
RoutingDecision select_experts(std::vector<std::vector<double>> layer_scores, const Selection& selection);

class Router {
 public:
  struct Layer {
    std::string name;                  // the matched module: the name its context is stored under
    std::uint64_t width = 0;           // d_in
    std::vector<std::string> modules;  // the modules scored on it: key, value or both
  };

  static Router build(const ExpertBank& bank, const RouterOptions& options);

  const std::vector<Layer>& layers() const { return layers_; }
  std::vector<std::string> layer_names() const;
  std::size_t experts() const { return experts_; }
  const RouterOptions& options() const { return options_; }

  // e_{t,l} for one episode's context: [expert][layer]. `threads` (0 = all cores) share the
  // products A h of one decision; the scores are the same bits for every value.
  std::vector<std::vector<double>> score(const EpisodeContext& context, unsigned threads = 1) const;
  RoutingDecision route(const EpisodeContext& context, unsigned threads = 1) const {
    return select_experts(score(context, threads), options_.selection);
  }

 private:
  using FloatRows = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  // One scored module: its experts' A are rows [first_row + offsets[t], first_row +
  // offsets[t + 1]) of the stacked matrix of its width; B^T B and ||dW||_F^2 per expert.
  struct ScoredModule {
    std::size_t stack = 0;  // index into stacks_
    Eigen::Index first_row = 0;
    std::vector<Eigen::Index> offsets;  // size experts + 1, relative to first_row
    std::vector<Eigen::MatrixXd> btb;   // r_t x r_t
    std::vector<double> norm2;          // ||dW_t||_F^2
  };
  // Every scored module's A of one input width, stacked in layer order: consecutive layers
  // that see one context (a shared one: GR00T's case) are scored by one GEMM, which reads the
  // context once for all of them.
  struct Stack {
    std::uint64_t width = 0;
    FloatRows a;
    std::vector<std::uint16_t> a_bf16;  // bf16 precision only: a rounded, in the kernel's layout
  };
  Router() = default;
  std::size_t experts_ = 0;
  RouterOptions options_;
  std::vector<Layer> layers_;
  std::vector<Stack> stacks_;
  std::vector<std::vector<ScoredModule>> modules_;  // [layer][module in layer]
};

// Routes the given episodes of a context file (all of them when `episodes` is empty) on
// `threads` workers (0 = all cores) over the episodes, or inside the decision when there is one;
// decision i belongs to episodes[i]. The decisions do not depend on `threads`. An error names
// the file and the episode.
std::vector<RoutingDecision> route_episodes(const Router& router, const ContextFile& file, std::vector<std::uint64_t> episodes,
                                            unsigned threads);

// Routing quality against labels (the quantities of the paper's Tables 5, 15 and 19).
struct RoutingSummary {
  std::size_t episodes = 0;
  double top1_accuracy = 0;  // ranking[0] == label
  double recall = 0;         // label among the selected experts
  double mean_k = 0;
  std::vector<std::size_t> k_histogram;             // [k - 1] -> episodes, k = 1..experts
  std::vector<std::vector<std::size_t>> confusion;  // [label][top-1 expert] -> episodes
  Json to_json() const;
};
// Precondition: one label per decision, each in [0, experts) (check_labels).
RoutingSummary summarize_routing(const std::vector<RoutingDecision>& decisions, const std::vector<std::int64_t>& labels,
                                 std::size_t experts);
// Throws kFormat naming the file and the episode for a label outside [0, experts).
void check_labels(const ContextFile& file, std::size_t experts);

// The context-guided merge of one decision: sum over selected t of gamma_t dW_t, as stacked
// factors; ranks are the summed ranks of the selected experts that adapt each module (0 where
// none does). Its record: method "context-guided", the experts, then the items of `provenance`
// (how the decision was reached: the router's options and layers, the context file and
// episode), then the decision. The bank must outlive it.
std::unique_ptr<Merge> make_routed_merge(const ExpertBank& bank, const RoutingDecision& decision, const Json& provenance);

}  // namespace pwmerge
