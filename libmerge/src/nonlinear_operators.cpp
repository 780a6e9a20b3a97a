#include <pwmerge/nonlinear_operators.h>

#include <pwmerge/consensus.h>
#include <pwmerge/core_space.h>
#include <pwmerge/error.h>
#include <pwmerge/low_rank.h>

#include "core_matrices.h"
#include "lapack_svd.h"
#include "magnitude_order.h"
#include "tall_basis.h"

#include <algorithm>
#include <cmath>

namespace pwmerge {
namespace {

double energy(const Eigen::VectorXd& s, Eigen::Index count) { return s.head(count).squaredNorm(); }

// Whether the leading `needed` triplets of a matrix can come from its factors: beyond their rank
// the singular value is 0 and the dense SVD's vectors there are an arbitrary basis, which the
// merge would then depend on; those matrices keep the dense route.
bool factors_serve(const LowRankUpdate* factors, Eigen::Index needed) {
  return factors && has_factored_svd(*factors) && factors->rank() >= needed;
}

}  // namespace

long long round_half_even(double value) {
  const double floor_v = std::floor(value);
  const double diff = value - floor_v;
  auto f = static_cast<long long>(floor_v);
  if (diff > 0.5) return f + 1;
  if (diff < 0.5) return f;
  return f % 2 == 0 ? f : f + 1;
}

namespace {

// The sign convention of every SVD here, Core Space's (apply_sign_convention): each left
// singular vector's largest-magnitude entry positive, its right singular vector flipped with it.
void orient(ThinSvd& svd) {
  Eigen::MatrixXd vt = svd.v.transpose();
  apply_sign_convention(svd.u, &vt);
  svd.v = vt.transpose();
}

}  // namespace

ThinSvd thin_svd(const Eigen::MatrixXd& x) {
  ThinSvd out = detail::lapack_thin_svd(x, "thin SVD");
  orient(out);
  return out;
}

bool has_factored_svd(const LowRankUpdate& f) { return f.rank() >= 1 && f.rank() <= std::min(f.b.rows(), f.a.cols()); }

ThinSvd factored_svd(const LowRankUpdate& f) {
  PWM_ASSERT(has_factored_svd(f));
  // B = Qb Rb and A^T = Qa Ra give B A = Qb (Rb Ra^T) Qa^T: the SVD of the k x k middle,
  // W S Z^T, makes (Qb W) S (Qa Z)^T the SVD of B A, with the singular vectors of its nonzero
  // singular values the same subspaces a dense SVD finds.
  const detail::ThinQr b = detail::householder_thin_qr(f.b);
  const detail::ThinQr a = detail::householder_thin_qr(f.a.transpose());
  const ThinSvd middle = detail::lapack_thin_svd(b.r * a.r.transpose(), "factored SVD");
  ThinSvd out{b.q * middle.u, middle.s, a.q * middle.v};
  orient(out);
  return out;
}

Eigen::MatrixXd polar_factor(const Eigen::MatrixXd& x) {
  const ThinSvd svd = thin_svd(x);
  return svd.u * svd.v.transpose();
}

Json TiesStats::to_json() const {
  return {{"kept_fraction_per_expert", kept_fraction_per_expert}, {"sign_conflict_fraction", sign_conflict_fraction},
          {"output_nonzero_fraction", output_nonzero_fraction}};
}

Json SpectrumStats::to_json() const {
  Json j = {{"singular_values", singular_values}};
  if (isotropic_value != 0) j["isotropic_value"] = isotropic_value;
  if (!energy_fraction_per_expert.empty()) j["energy_fraction_per_expert"] = energy_fraction_per_expert;
  if (common_dims) j["common_dims"] = common_dims;
  return j;
}

namespace {
std::vector<double> descending(const Eigen::VectorXd& s) {
  std::vector<double> out(s.data(), s.data() + s.size());
  std::sort(out.begin(), out.end(), std::greater<>());
  return out;
}
}  // namespace

Eigen::Index magnitude_keep_count(double density, Eigen::Index numel) {
  return static_cast<Eigen::Index>(std::floor(density * static_cast<double>(numel)));
}

Eigen::MatrixXd magnitude_trim(const Eigen::MatrixXd& t, double density) {
  PWM_ASSERT(density > 0 && density <= 1);
  return magnitude_band(t, 0, magnitude_keep_count(density, t.size()));
}

Eigen::MatrixXd magnitude_band(const Eigen::MatrixXd& t, Eigen::Index skip, Eigen::Index keep) {
  PWM_ASSERT(skip >= 0 && keep >= 0 && skip + keep <= t.size());
  return detail::MagnitudeBand(t, skip, skip + keep).select(t);
}

namespace {

template <typename Matrices>
Eigen::MatrixXd ties_of(Matrices& matrices, double density, SignMethod sign, TiesStats* stats) {
  PWM_ASSERT(density > 0 && density <= 1);
  const Eigen::Index rows = matrices.rows(), cols = matrices.cols(), numel = rows * cols;
  const Eigen::Index keep = magnitude_keep_count(density, numel);
  // Each expert's matrix is taken once (formed once, where it comes from factors): its trim is
  // found as a boundary and applied a column at a time as the consensus takes the column, so no
  // trimmed matrix is formed.
  ConsensusMerge consensus(rows, cols, sign == SignMethod::kMass ? Election::kUnweightedMass : Election::kUnweightedCount, Divisor::kCount);
  std::vector<double> column(static_cast<std::size_t>(rows));
  for (std::size_t t = 0; t < matrices.size(); ++t) {
    const Eigen::MatrixXd& x = matrices.whole(t);
    const detail::MagnitudeBand band(x, 0, keep);
    for (Eigen::Index j = 0; j < cols; ++j) {
      band.select_column(x, j, column.data());
      consensus.add_column(j, column.data(), 1.0);
    }
  }
  ConsensusCounts counts;
  Eigen::MatrixXd merged = consensus.result(&counts);
  if (stats) *stats = TiesStats::from_counts(keep, numel, counts.touched, counts.conflicts, counts.nonzero);
  return merged;
}

}  // namespace

Eigen::MatrixXd ties_merge(const std::vector<Eigen::MatrixXd>& tensors, double density, SignMethod sign, TiesStats* stats) {
  detail::HeldMatrices held(tensors);
  return ties_of(held, density, sign, stats);
}

TiesStats TiesStats::from_counts(std::int64_t kept, std::int64_t numel, std::int64_t touched, std::int64_t conflicts, std::int64_t nonzero) {
  TiesStats s;
  s.kept_fraction_per_expert = static_cast<double>(kept) / static_cast<double>(numel);
  s.sign_conflict_fraction = touched ? static_cast<double>(conflicts) / static_cast<double>(touched) : 0.0;
  s.output_nonzero_fraction = static_cast<double>(nonzero) / static_cast<double>(numel);
  return s;
}

namespace {

template <typename Matrices>
Eigen::MatrixXd sum_of(Matrices& matrices) {
  Eigen::MatrixXd sum = Eigen::MatrixXd::Zero(matrices.rows(), matrices.cols());
  for (std::size_t t = 0; t < matrices.size(); ++t) sum += matrices.whole(t);
  return sum;
}

template <typename Matrices>
Eigen::MatrixXd iso_c_of(Matrices& matrices, SpectrumStats* stats) {
  const Eigen::MatrixXd sum = sum_of(matrices);
  const ThinSvd svd = thin_svd(sum);
  const double mean = svd.s.size() ? svd.s.mean() : 0.0;
  if (stats) {
    stats->singular_values = descending(svd.s);
    stats->isotropic_value = mean;
    // Each expert's share of the summed update, <M_t, sum> / ||sum||^2 (the shares add to 1).
    const double total = sum.squaredNorm();
    stats->energy_fraction_per_expert.clear();
    for (std::size_t t = 0; t < matrices.size(); ++t)
      stats->energy_fraction_per_expert.push_back(total > 0 ? (matrices.whole(t).array() * sum.array()).sum() / total : 0.0);
  }
  return mean * svd.u * svd.v.transpose();
}

template <typename Matrices>
Eigen::MatrixXd iso_cts_of(Matrices& matrices, double common_fraction, SpectrumStats* stats) {
  PWM_ASSERT(common_fraction > 0 && common_fraction <= 1);
  const auto k_experts = static_cast<Eigen::Index>(matrices.size());
  const Eigen::Index m = matrices.rows(), n = matrices.cols(), q = std::min(m, n);
  const auto k0 = static_cast<Eigen::Index>(std::floor(common_fraction * static_cast<double>(q)));
  const Eigen::Index specific_total =
      static_cast<Eigen::Index>(round_half_even(static_cast<double>(q - k0) / static_cast<double>(k_experts))) * k_experts;
  const Eigen::Index common = q - specific_total, per_expert = specific_total / k_experts;
  const ThinSvd sum = thin_svd(sum_of(matrices));
  Eigen::MatrixXd u_all(m, q), v_all(n, q);
  Eigen::VectorXd s_all(q);
  if (stats) stats->energy_fraction_per_expert.clear();
  Eigen::Index at = 0;
  if (per_expert > 0) {
    const Eigen::MatrixXd u_c = sum.u.leftCols(common);
    for (std::size_t i = 0; i < matrices.size(); ++i) {
      const LowRankUpdate* f = matrices.factors(i);
      // (I - U_c U_c^T) B A = ((I - U_c U_c^T) B) A: the residual keeps the core's factored form.
      LowRankUpdate residual_factors;
      if (f) residual_factors = {f->b - u_c * (u_c.transpose() * f->b), f->a};
      ThinSvd residual;
      if (factors_serve(f ? &residual_factors : nullptr, per_expert)) {
        residual = factored_svd(residual_factors);
      } else {
        const Eigen::MatrixXd& t = matrices.whole(i);
        residual = thin_svd(t - u_c * (u_c.transpose() * t));
      }
      u_all.middleCols(at, per_expert) = residual.u.leftCols(per_expert);
      v_all.middleCols(at, per_expert) = residual.v.leftCols(per_expert);
      s_all.segment(at, per_expert) = residual.s.head(per_expert);
      if (stats) {
        const double norm2 = matrices.whole(i).squaredNorm();
        stats->energy_fraction_per_expert.push_back(norm2 > 0 ? energy(residual.s, per_expert) / norm2 : 0.0);
      }
      at += per_expert;
    }
  }
  u_all.middleCols(at, common) = sum.u.leftCols(common);
  v_all.middleCols(at, common) = sum.v.leftCols(common);
  s_all.segment(at, common) = sum.s.head(common);
  const double mean = s_all.mean();
  if (stats) {
    stats->singular_values = descending(s_all);
    stats->isotropic_value = mean;
    stats->common_dims = common;
  }
  // No task-specific directions: exactly ISO-C (the polar factor of an orthonormal basis is itself).
  if (per_expert == 0) return mean * sum.u * sum.v.transpose();
  return mean * polar_factor(u_all) * polar_factor(v_all).transpose();
}

template <typename Matrices>
Eigen::MatrixXd tsv_of(Matrices& matrices, SpectrumStats* stats) {
  const auto k_experts = static_cast<Eigen::Index>(matrices.size());
  const Eigen::Index m = matrices.rows(), n = matrices.cols(), q = std::min(m, n);
  const Eigen::Index per_expert = q / k_experts;
  Eigen::MatrixXd u_cat = Eigen::MatrixXd::Zero(m, q), v_cat = Eigen::MatrixXd::Zero(n, q);
  Eigen::VectorXd s_cat = Eigen::VectorXd::Zero(q);
  if (stats) stats->energy_fraction_per_expert.clear();
  for (Eigen::Index t = 0; t < k_experts; ++t) {
    const auto i = static_cast<std::size_t>(t);
    const LowRankUpdate* f = matrices.factors(i);
    const ThinSvd svd = factors_serve(f, per_expert) ? factored_svd(*f) : thin_svd(matrices.whole(i));
    u_cat.middleCols(t * per_expert, per_expert) = svd.u.leftCols(per_expert);
    v_cat.middleCols(t * per_expert, per_expert) = svd.v.leftCols(per_expert);
    s_cat.segment(t * per_expert, per_expert) = svd.s.head(per_expert);
    if (stats) {
      const double total = svd.s.squaredNorm();
      stats->energy_fraction_per_expert.push_back(total > 0 ? energy(svd.s, per_expert) / total : 0.0);
    }
  }
  if (stats) stats->singular_values = descending(s_cat);
  return polar_factor(u_cat) * s_cat.asDiagonal() * polar_factor(v_cat).transpose();
}

}  // namespace

Eigen::MatrixXd iso_c_merge(const std::vector<Eigen::MatrixXd>& tensors, SpectrumStats* stats) {
  detail::HeldMatrices held(tensors);
  return iso_c_of(held, stats);
}

Eigen::MatrixXd iso_cts_merge(const std::vector<Eigen::MatrixXd>& tensors, double common_fraction, SpectrumStats* stats,
                              const std::vector<LowRankUpdate>* factors) {
  detail::HeldMatrices held(tensors, factors);
  return iso_cts_of(held, common_fraction, stats);
}

Eigen::MatrixXd tsv_merge(const std::vector<Eigen::MatrixXd>& tensors, SpectrumStats* stats, const std::vector<LowRankUpdate>* factors) {
  detail::HeldMatrices held(tensors, factors);
  return tsv_of(held, stats);
}

// Each operator below takes Core Space cores from their factors alone when the compiler left them
// unformed (MethodInfo::cores_from_factors: OperatorInput::tensors empty).
Eigen::MatrixXd ties_operator(const OperatorInput& in, const MergeOptions& o, Json* diagnostics) {
  TiesStats stats;
  Eigen::MatrixXd merged = visit_matrices(in, [&](auto& m) { return ties_of(m, *o.density, *o.sign_method, &stats); });
  if (diagnostics) *diagnostics = stats.to_json();
  return merged;
}

namespace {
Eigen::MatrixXd with_spectrum(Eigen::MatrixXd merged, const SpectrumStats& stats, Json* diagnostics) {
  if (diagnostics) *diagnostics = stats.to_json();
  return merged;
}
}  // namespace

Eigen::MatrixXd iso_c_operator(const OperatorInput& in, const MergeOptions&, Json* diagnostics) {
  SpectrumStats stats;
  return with_spectrum(visit_matrices(in, [&](auto& m) { return iso_c_of(m, &stats); }), stats, diagnostics);
}
Eigen::MatrixXd iso_cts_operator(const OperatorInput& in, const MergeOptions& o, Json* diagnostics) {
  SpectrumStats stats;
  return with_spectrum(visit_matrices(in, [&](auto& m) { return iso_cts_of(m, *o.common_fraction, &stats); }), stats, diagnostics);
}
Eigen::MatrixXd tsv_operator(const OperatorInput& in, const MergeOptions&, Json* diagnostics) {
  SpectrumStats stats;
  return with_spectrum(visit_matrices(in, [&](auto& m) { return tsv_of(m, &stats); }), stats, diagnostics);
}

}  // namespace pwmerge
