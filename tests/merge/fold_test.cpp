// The checkpoint fold (fold.h): W0 + lambda dW from a product formed once per module and shared
// by every lambda of a sweep. Checked against the fold it replaced (the product accumulated into
// W0 inside the GEMM, for each lambda its own), bit for bit where the two agree by arithmetic
// (lambda 1, and lambda a power of two), and element by element against its own definition
// otherwise; errors still name the element by its place in the whole tensor, past the first
// chunk the fold works in.
#include "merge/bank_fixture.h"

#include "fold.h"
#include "gemm.h"

#include <pwmerge/error.h>
#include <pwmerge/formats/dtype.h>

#include <gtest/gtest.h>

#include <cstring>
#include <vector>

namespace pwmerge::test {
namespace {

using detail::FoldTerm;
using detail::RowMajorF;

// 64 x 100 weights (6,400 elements: more than one of the fold's 2,048-element chunks), rank 24.
constexpr Eigen::Index kRows = 64, kCols = 100, kRank = 24;

class Fold : public ::testing::Test {
 protected:
  Fold() : bank_(one_module_bank(dir_.path(), 2, 3)), module_(bank_.modules().front()) {
    // The bank supplies the module's experts (named in errors); the shape is this test's own.
    module_.rows = kRows;
    module_.cols = kCols;
    const RowMajorF w = random_matrix(kRows, kCols, 1).cast<float>();
    w0_.assign(w.data(), w.data() + w.size());
    update_.low_rank = {random_matrix(kRows, kRank, 2) * 0.05, random_matrix(kRank, kCols, 3)};
  }

  // The fold before the shared product: W0 += (lambda B) A through the same GEMM, then encoded.
  std::vector<std::byte> accumulated(double lambda, Dtype dtype) const {
    std::vector<float> w = w0_;
    const RowMajorF b = (lambda * update_.low_rank.b).cast<float>();
    const RowMajorF a = update_.low_rank.a.cast<float>();
    detail::gemm_accumulate_f32(kRows, kCols, kRank, b.data(), kRank, a.data(), kCols, w.data(), kCols);
    std::vector<std::byte> out(w.size() * dtype_bits(dtype) / 8);
    encode_from_float(dtype, w, out);
    return out;
  }

  std::vector<std::byte> folded(const ModuleUpdate& update, double lambda, Dtype dtype) const {
    ModuleUpdate copy = update;
    const FoldTerm term(module_, std::move(copy));
    const detail::Buffer b = term.fold(w0_, bank_, module_, lambda, dtype);
    return {b.data.get(), b.data.get() + b.size};
  }

  TempDir dir_;
  ExpertBank bank_;
  BankModule module_;
  std::vector<float> w0_;
  ModuleUpdate update_;
};

TEST_F(Fold, EqualsTheAccumulatedFoldBitForBitAtLambdaOneAndPowersOfTwo) {
  // fl32(W0 + P) with P = fl32(B A) is what the GEMM gave accumulating B A into W0 (one rounding
  // of the same sum); scaling B by a power of two scales every product and sum exactly.
  for (const Dtype dtype : {Dtype::kF32, Dtype::kBF16, Dtype::kF16})
    for (const double lambda : {1.0, 0.5, 0.25, 2.0}) EXPECT_EQ(folded(update_, lambda, dtype), accumulated(lambda, dtype)) << lambda;
}

TEST_F(Fold, IsWPlusLambdaTimesTheFloatProductRoundedOnce) {
  std::vector<float> product(static_cast<std::size_t>(kRows * kCols), 0.0f);
  const RowMajorF b = update_.low_rank.b.cast<float>(), a = update_.low_rank.a.cast<float>();
  detail::gemm_accumulate_f32(kRows, kCols, kRank, b.data(), kRank, a.data(), kCols, product.data(), kCols);
  for (const double lambda : {0.3, 0.8, -1.7}) {
    const std::vector<std::byte> out = folded(update_, lambda, Dtype::kF32);
    std::size_t moved = 0;
    const std::vector<std::byte> before = accumulated(lambda, Dtype::kF32);
    for (std::size_t i = 0; i < product.size(); ++i) {
      float v, old;
      std::memcpy(&v, out.data() + 4 * i, 4);
      std::memcpy(&old, before.data() + 4 * i, 4);
      ASSERT_EQ(v, static_cast<float>(static_cast<double>(w0_[i]) + lambda * static_cast<double>(product[i]))) << i;
      // Against the fold it replaced: the same value to rounding (a few float ulps of the update).
      EXPECT_NEAR(v, old, 4e-7 * (std::abs(old) + 1.0)) << i;
      moved += v != old;
    }
    EXPECT_GT(moved, 0u) << "lambda " << lambda << ": no element rounded differently; the test would not see a change of route";
  }
}

TEST_F(Fold, ADenseUpdateIsAddedInFloat) {
  ModuleUpdate dense;
  dense.dense = random_matrix(kRows, kCols, 4);
  const std::vector<std::byte> out = folded(dense, 0.3, Dtype::kF32);
  for (Eigen::Index i = 0; i < kRows; ++i)
    for (Eigen::Index j = 0; j < kCols; ++j) {
      float v;
      std::memcpy(&v, out.data() + 4 * (i * kCols + j), 4);
      ASSERT_EQ(v, w0_[static_cast<std::size_t>(i * kCols + j)] + static_cast<float>(0.3 * dense.dense(i, j))) << i << ", " << j;
    }
}

TEST_F(Fold, AnElementPastTheFirstChunkIsNamedByItsPlaceInTheTensor) {
  // Row 40, column 7 (element 4,007, in the second chunk) alone: infinite (24 products of 1e40),
  // then only out of F16's range (24 of 1e4); the rest of row 40 and column 7 stays finite.
  ModuleUpdate bad = update_;
  bad.low_rank.b.row(40).setConstant(1e20);
  bad.low_rank.a.col(7).setConstant(1e20);
  const Caught inf = catch_error([&] { folded(bad, 1.0, Dtype::kBF16); });
  EXPECT_EQ(inf.category, ErrorCategory::kNumeric);
  EXPECT_NE(inf.what.find("not finite at element [40, 7]"), std::string::npos) << inf.what;
  EXPECT_EQ(inf.tensor, module_.base_tensor);
  ModuleUpdate large = update_;
  large.low_rank.b.row(40).setConstant(100.0);
  large.low_rank.a.col(7).setConstant(100.0);
  const Caught range = catch_error([&] { folded(large, 1.0, Dtype::kF16); });
  EXPECT_NE(range.what.find("out of the F16 range at element [40, 7]"), std::string::npos) << range.what;
  EXPECT_FALSE(catch_error([&] { folded(large, 1.0, Dtype::kBF16); }).thrown);  // BF16 holds 2.4e5
}

}  // namespace
}  // namespace pwmerge::test
