// pwmerge/operators.h — the merge methods, their options, and what an operator is given.
//
//   wa       dW = lambda * sum_t w_t dW_t / sum_t w_t   (the mean when all weights are 1)
//   ta       dW = lambda * sum_t w_t dW_t               (task arithmetic)
//   ties, iso-c, iso-cts, tsv          nonlinear_operators.h
//   magnitude-prune                    magnitude_prune.h
//   dare, dare-ties                    dare.h        (random: --seed)
//   breadcrumbs, breadcrumbs-ties      breadcrumbs.h
//   della, della-ties                  della.h       (random: --seed)
//   cart                               cart.h
//   model-stock                        model_stock.h
//   nuslerp, slerp                     nuslerp.h, slerp.h
//   ssr      dW = lambda * B_c R A_c, R = Q_bar (G_bar + ridge I)^-1 from calibration data (ssr.h)
// Each nonlinear operator takes the K matrices of one module: the Core Space cores M_t by
// default (space = core), or the dense updates dW_t with space = weight, which is what the
// original papers and mergekit/PEFT do. WA and TA are linear and exact in both spaces. An
// expert that does not adapt a module contributes a zero update there: WA still divides by the
// sum over all experts; the nonlinear methods merge the experts that adapt the module.
//
// Contract
//  * A parameter left unset takes its method's default (the registry's, methods.h);
//    resolved() fills them in. is_valid() reports the first problem in library terms, naming
//    the parameter as the registry does ("density = 1.5: must be in (0, 1]", "gamma given
//    with method ties: ties takes no gamma", "density: breadcrumbs has no default, a value is
//    needed"); the CLI turns it into a usage error naming the flag.
//  * lambda is applied by the compiler (one output per value of `lambdas`), never inside an
//    operator, so a lambda sweep shares every other computation (random masks included).
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <Eigen/Dense>

#include <pwmerge/formats/json.h>

namespace pwmerge {

struct LowRankUpdate;

enum class MergeMethod {
  kWA, kTA, kTIES, kISOC, kISOCTS, kTSV, kSSR, kMagnitudePrune,
  kDare, kDareTies, kBreadcrumbs, kBreadcrumbsTies, kDella, kDellaTies, kCart, kModelStock, kNuSlerp, kSlerp,
};
// Where a nonlinear method merges: the Core Space cores, the dense updates, or the KnOTS objects
// (knots_space.h). The value is also the space index random draws are keyed by (counter_rng.h).
enum class MergeSpace { kCore = 0, kWeight = 1, kKnots = 2 };
// How TIES elects a sign per entry: from the sum of the kept values (mass) or of their signs (count).
enum class SignMethod { kMass, kCount };
// How dare and della rescale an expert's surviving entries: by 1/p (the papers, PEFT), by one
// factor matching the expert's L1 norm (mergekit's default), or not at all.
enum class Rescale { kInverse, kL1, kNone };

// The registry's name of a method ("magnitude-prune"), and back (nullopt for unknown names and
// for methods that are not a MergeMethod, such as the routed context-guided merge).
const char* method_name(MergeMethod method);
std::optional<MergeMethod> parse_method(std::string_view name);
bool is_linear(MergeMethod method);
const char* space_name(MergeSpace space);
std::optional<MergeSpace> parse_space(std::string_view name);

struct MergeOptions {
  MergeMethod method = MergeMethod::kWA;
  // One of the method's spaces; unset = its default (core, except slerp: weight).
  std::optional<MergeSpace> space;
  // Scales of the merged update; one output per value. The paper's validated choices are 0.8
  // (TIES), 0.3 (TSV) and 0.4 (ISO-CTS); the default is 1.0 for every method.
  std::vector<double> lambdas = {1.0};
  // One weight per expert in input order (the methods whose registry entry lists "weights");
  // empty means all 1.
  std::vector<double> weights;
  // The method's own parameters (methods.h describes each); unset = the method's default.
  std::optional<double> density;          // fraction of entries kept (or keep probability) per expert
  std::optional<double> gamma;            // breadcrumbs: fraction of largest-magnitude outliers dropped
  std::optional<double> epsilon;          // della: half-width of the keep-probability window
  std::optional<double> beta;             // cart: scale of the low-rank task-specific part
  std::optional<double> rank_fraction;    // cart: truncation rank as a fraction of min(rows, cols)
  std::optional<double> t;                // nuslerp: interpolation position, 0 = first expert
  std::optional<double> common_fraction;  // iso-cts: share of the common subspace
  // ssr: ridge on the token-normalised correlation G/N. A zero ridge leaves G_bar singular
  // whenever experts share directions, so it is refused.
  std::optional<double> ridge;
  std::optional<SignMethod> sign_method;  // ties, dare-ties
  std::optional<Rescale> rescale;         // dare, della and their -ties variants
  std::optional<std::uint64_t> seed;      // random methods: the counter-based generator's key (counter_rng.h)

  bool is_valid(std::size_t expert_count, std::string* error) const;
  // Every parameter the method takes set (given or default); the others unset. Precondition: valid.
  MergeOptions resolved() const;
};

// The field of a numeric registry parameter ("density", "gamma", ...), nullptr for any other
// name: validation, the CLI, the manifest record and its inverse share this one mapping.
std::optional<double> MergeOptions::*numeric_option(std::string_view name);

// A choice parameter's value as the registry spells it ("mass", "l1"); nullopt when unset or
// `name` is not a choice field. set_choice() sets it from such a spelling and returns false for
// an unknown value or name. Validation, the CLI, the record and its inverse share these two.
std::optional<std::string> choice_text(const MergeOptions& options, std::string_view name);
bool set_choice(MergeOptions& options, std::string_view name, std::string_view value);

// c_t for the linear methods (lambda not included); size == expert_count. Precondition: valid.
std::vector<double> expert_coefficients(const MergeOptions& options, std::size_t expert_count);

// sum_t c_t M_t over the given cores, where coefficient_of[i] is the coefficient of cores[i].
Eigen::MatrixXd linear_merge(const std::vector<Eigen::MatrixXd>& cores, const std::vector<double>& coefficient_of);

// What a nonlinear operator is given for one module: the matrices of the experts that adapt
// it (cores or dense updates, all one shape), each one's weight and bank index (the key of
// random draws, with the module's name and the space), in bank order.
struct OperatorInput {
  // The K matrices; empty in Core Space when the compiler left the cores as their factors for an
  // operator whose registry entry says cores_from_factors (factors below then holds them).
  const std::vector<Eigen::MatrixXd>& tensors;
  const std::vector<double>& weights;
  const std::vector<std::size_t>& experts;
  std::string_view module;
  MergeSpace space = MergeSpace::kCore;
  // The module's base weight W0 (m x n, as stored), for methods whose registry entry says
  // needs_base (slerp); null otherwise.
  const Eigen::MatrixXd* base_weight = nullptr;
  // In Core Space, each core as its factors: tensors[t] = (*factors)[t].b * (*factors)[t].a,
  // (U_B^T B_t)(A_t V_A), of rank at most r_t. Operators that take SVDs of single cores use them
  // (factored_svd); null in the other spaces.
  const std::vector<LowRankUpdate>* factors = nullptr;
};
// A nonlinear method's operator: the merged matrix before lambda, its diagnostics in `diagnostics`
// (a JSON object, filled when not null). `options` are resolved and valid; a module the operator
// cannot merge (e.g. one expert where two are needed) throws kUsage naming it.
using MatrixOperator = Eigen::MatrixXd (*)(const OperatorInput& input, const MergeOptions& options, Json* diagnostics);

// "1,2.5,3" -> {1, 2.5, 3}: every item a finite number; throws kUsage naming `flag`.
std::vector<double> parse_number_list(const std::string& text, const std::string& flag);
// "0.1,0.5,0.8" (no repeats) or "START:STOP:STEP" (inclusive of STOP up to rounding) -> values; throws
// kUsage naming `flag` on anything else.
std::vector<double> parse_lambda_list(const std::string& text, const std::string& flag);
// The shortest decimal that reads back as `v` ("0.8", "1e-05"), locale-free.
std::string number_text(double v);
// The folder name of one value in a sweep: "lambda-0.8" (shortest round-trip decimal).
std::string lambda_folder_name(double lambda);

}  // namespace pwmerge
