// breadcrumbs and breadcrumbs-ties: the reference's hand-worked cases (operators-more.md
// section 3, after mergekit's sparsify.magnitude_outliers and its consensus "sum"), the n_top
// reduction, gamma 0 = magnitude pruning (where mergekit zeroes the expert), density 1 = the
// expert, and the required density.
#include "merge/bank_fixture.h"

#include <pwmerge/breadcrumbs.h>
#include <pwmerge/nonlinear_operators.h>
#include <pwmerge/static_merge.h>

#include <gtest/gtest.h>

namespace pwmerge::test {
namespace {

const Eigen::MatrixXd kR = mat({{1, 2, 3, 4, 5}, {6, 7, 8, 9, 10}});

TEST(Breadcrumbs, DropsTheOutliersAndTheSmallestEntries) {
  // d 0.5, gamma 0.1: 10 is dropped as an outlier, 1..4 as small.
  EXPECT_EQ(breadcrumbs_band(kR, 0.5, 0.1), mat({{0, 0, 0, 0, 5}, {6, 7, 8, 9, 0}}));
  // d 0.9, gamma 0.2: keep 9 + top 2 > 10, so top shrinks to 1 and exactly 9 survive.
  EXPECT_EQ(breadcrumbs_counts(0.9, 0.2, 10), (std::pair<Eigen::Index, Eigen::Index>{9, 1}));
  EXPECT_EQ(breadcrumbs_band(kR, 0.9, 0.2), mat({{1, 2, 3, 4, 5}, {6, 7, 8, 9, 0}}));
  // Negative values rank by magnitude; ties go to the lower row-major index.
  EXPECT_EQ(breadcrumbs_band(mat({{-3, 3, 1}, {3, 2, -1}}), 0.5, 0.2), mat({{0, 3, 0}, {3, 2, 0}}));
}

TEST(Breadcrumbs, DegenerateParameters) {
  // gamma N < 1 removes no outlier: magnitude pruning (mergekit's slice zeroes the expert here).
  for (const double gamma : {0.0, 0.05})
    EXPECT_EQ(breadcrumbs_band(kR, 0.3, gamma), magnitude_trim(kR, 0.3)) << gamma;
  for (const double gamma : {0.0, 0.1, 0.5}) EXPECT_EQ(breadcrumbs_band(kR, 1.0, gamma), kR) << gamma;  // d 1: the expert
}

TEST(Breadcrumbs, LinearAndTiesCombinations) {
  const Eigen::MatrixXd p = mat({{3, -2}, {1, 4}}), q = mat({{-1, 3}, {2, -5}});
  MergeOptions o;
  o.method = MergeMethod::kBreadcrumbsTies;
  o.density = 1.0;
  // Sign elected from the weighted values, agreeing weighted values summed (normalize false).
  EXPECT_EQ(merge_matrices(o, {p, q}, {1.0, 1.0}), mat({{3, 3}, {3, -5}}));
  EXPECT_EQ(merge_matrices(o, {p, q}, {1.0, 2.0}), mat({{3, 6}, {5, -10}}));
  o.method = MergeMethod::kBreadcrumbs;
  o.density = 0.5;
  o.gamma = 0.1;
  EXPECT_EQ(merge_matrices(o, {kR, -kR}, {2.0, 1.0}), breadcrumbs_band(kR, 0.5, 0.1));  // 2 band - band
}

TEST(Breadcrumbs, DensityMustBeGiven) {
  MergeOptions o;
  o.method = MergeMethod::kBreadcrumbs;
  std::string error;
  EXPECT_FALSE(o.is_valid(2, &error));
  EXPECT_EQ(error, "density: breadcrumbs has no default, a value is needed");
  o.density = 0.5;
  EXPECT_TRUE(o.is_valid(2, &error)) << error;
  EXPECT_EQ(*o.resolved().gamma, 0.01);
}

}  // namespace
}  // namespace pwmerge::test
