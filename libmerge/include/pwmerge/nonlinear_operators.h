// pwmerge/nonlinear_operators.h — TIES, ISO-C, ISO-CTS and TSV on a list of matrices.
//
// Each operator takes the K matrices of one module — the Core Space cores M_t (the default)
// or the dense updates dW_t (--space weight) — and returns the merged matrix before lambda;
// the caller reconstructs dW and applies lambda. Definitions:
//
//  TIES   per matrix keep exactly floor(density * numel) entries of largest magnitude, ties
//         broken by the lower row-major flat index; elect a sign per entry from the sum of the
//         kept values (mass) or of their signs (count), a zero sum electing +1; the merged
//         entry is the mean of the kept values that carry the elected sign (zeros never count).
//  ISO-C  SVD of sum_t M_t; every singular value replaced by the mean of all min(m, n) of
//         them, zeros included.
//  ISO-CTS q = min(m, n); k0 = floor(f q); S = round_half_even((q - k0) / K) * K; the common
//         subspace is the top q - S singular triplets of sum_t M_t; each matrix contributes the
//         top S/K triplets of its residual (I - U_c U_c^T) M_t; the concatenated U and V are
//         replaced by their polar factors and every singular value by the mean of the q
//         concatenated ones.
//  TSV    each matrix contributes its top floor(q / K) singular triplets, concatenated (zero
//         padding when K floor(q/K) < q); U and V replaced by their polar factors; the
//         concatenated singular values kept.
//
// Contract: deterministic (fixed tie-breaking, single-threaded SVDs, largest-entry-positive
// sign convention on singular vectors); inputs all the same shape (asserted); diagnostics are
// filled when a pointer is given.
#pragma once

#include <pwmerge/formats/json.h>
#include <pwmerge/low_rank.h>
#include <pwmerge/operators.h>

#include <Eigen/Dense>

#include <vector>

namespace pwmerge {

struct TiesStats {
  double kept_fraction_per_expert = 0;  // floor(density numel) / numel
  double sign_conflict_fraction = 0;    // entries with kept values of both signs / entries with any kept value
  double output_nonzero_fraction = 0;   // nonzero merged entries / numel
  Json to_json() const;
  // From the counts every TIES implementation tallies.
  static TiesStats from_counts(std::int64_t kept, std::int64_t numel, std::int64_t touched, std::int64_t conflicts, std::int64_t nonzero);
};

struct SpectrumStats {
  // ISO-C: the spectrum of sum_t M_t; ISO-CTS: the q concatenated values; TSV: the kept
  // values. Descending.
  std::vector<double> singular_values;
  double isotropic_value = 0;  // ISO: the value every singular value is replaced by
  // TSV: share of each expert's energy (sum sigma^2) in its kept triplets; ISO-CTS: share in
  // its task-specific triplets; ISO-C: each expert's share <M_t, S> / ||S||^2 of the sum S.
  std::vector<double> energy_fraction_per_expert;
  long long common_dims = 0;  // ISO-CTS
  Json to_json() const;
};

// The trim of TIES and magnitude pruning: exactly floor(density * numel) entries of largest
// magnitude kept (ties to the lower row-major index), the rest zero. density in (0, 1].
Eigen::MatrixXd magnitude_trim(const Eigen::MatrixXd& tensor, double density);
Eigen::Index magnitude_keep_count(double density, Eigen::Index numel);
// The entries ranked skip .. skip + keep - 1 in that order (0 = the largest magnitude), the rest
// zero: magnitude_trim is the band skip = 0; Breadcrumbs skips the outliers. skip + keep <= numel.
Eigen::MatrixXd magnitude_band(const Eigen::MatrixXd& tensor, Eigen::Index skip, Eigen::Index keep);

Eigen::MatrixXd ties_merge(const std::vector<Eigen::MatrixXd>& tensors, double density, SignMethod sign, TiesStats* stats);
Eigen::MatrixXd iso_c_merge(const std::vector<Eigen::MatrixXd>& tensors, SpectrumStats* stats);
// With `factors` (tensors[t] = factors[t].b * factors[t].a, as OperatorInput::factors), the
// SVD of each matrix (TSV) or of its residual (ISO-CTS) is taken from its factors when the
// triplets kept per matrix do not exceed its rank (factored_svd); otherwise densely.
Eigen::MatrixXd iso_cts_merge(const std::vector<Eigen::MatrixXd>& tensors, double common_fraction, SpectrumStats* stats,
                              const std::vector<LowRankUpdate>* factors = nullptr);
Eigen::MatrixXd tsv_merge(const std::vector<Eigen::MatrixXd>& tensors, SpectrumStats* stats, const std::vector<LowRankUpdate>* factors = nullptr);

// The registry's operators (operators.h MatrixOperator) for the four methods above. Given no
// tensors (a Core Space left as factors, MethodInfo::cores_from_factors), they form each matrix
// from OperatorInput::factors when they need it, with the same bits.
Eigen::MatrixXd ties_operator(const OperatorInput& input, const MergeOptions& options, Json* diagnostics);
Eigen::MatrixXd iso_c_operator(const OperatorInput& input, const MergeOptions& options, Json* diagnostics);
Eigen::MatrixXd iso_cts_operator(const OperatorInput& input, const MergeOptions& options, Json* diagnostics);
Eigen::MatrixXd tsv_operator(const OperatorInput& input, const MergeOptions& options, Json* diagnostics);

// Python's round(): nearest integer, halves to the even neighbour (ISO-CTS subspace sizes).
long long round_half_even(double value);
// Polar factor P Q^T of X = P S Q^T (thin SVD).
Eigen::MatrixXd polar_factor(const Eigen::MatrixXd& x);

struct ThinSvd {
  Eigen::MatrixXd u;  // m x q
  Eigen::VectorXd s;  // q, descending
  Eigen::MatrixXd v;  // n x q
};
// Deterministic thin SVD in double (LAPACK's dgesdd from OpenBLAS, single-threaded);
// each left singular vector's largest-magnitude entry made positive (v flipped with it).
ThinSvd thin_svd(const Eigen::MatrixXd& x);
// The thin SVD of a matrix given as factors, B A (B: m x k, A: k x n, k <= min(m, n)): its k
// leading triplets (the rest have singular value 0) from two thin QRs and the SVD of a k x k
// matrix, O((m + n) k^2) instead of the dense SVD's O(m n min(m, n)); same sign convention.
// The singular values agree with thin_svd(B * A)'s to rounding, and so do the singular vectors
// of distinct nonzero singular values; for repeated or zero ones any orthonormal basis of the
// subspace is an SVD, and the two routes may pick different ones.
bool has_factored_svd(const LowRankUpdate& factors);  // k in [1, min(m, n)]
ThinSvd factored_svd(const LowRankUpdate& factors);

}  // namespace pwmerge
