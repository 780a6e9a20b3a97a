// The counter-based generator of the random operators (counter_rng.h): Philox4x32-10 against
// the Random123 library's known-answer vectors (kat_vectors, philox4x32_10), and the keyed
// streams pwmerge draws from: uniform on [0, 1), distinct per seed, module, expert and space.
#include <pwmerge/counter_rng.h>

#include <gtest/gtest.h>

#include <cmath>

namespace pwmerge {
namespace {

TEST(CounterRng, Philox4x32x10MatchesTheRandom123KnownAnswers) {
  EXPECT_EQ(philox4x32_10({0, 0, 0, 0}, {0, 0}), (PhiloxCounter{0x6627e8d5u, 0xe169c58du, 0xbc57ac4cu, 0x9b00dbd8u}));
  EXPECT_EQ(philox4x32_10({0xffffffffu, 0xffffffffu, 0xffffffffu, 0xffffffffu}, {0xffffffffu, 0xffffffffu}),
            (PhiloxCounter{0x408f276du, 0x41c83b0eu, 0xa20bc7c6u, 0x6d5451fdu}));
  EXPECT_EQ(philox4x32_10({0x243f6a88u, 0x85a308d3u, 0x13198a2eu, 0x03707344u}, {0xa4093822u, 0x299f31d0u}),
            (PhiloxCounter{0xd16cfe09u, 0x94fdccebu, 0x5001e420u, 0x24126ea1u}));
  static_assert(philox4x32_10({0, 0, 0, 0}, {0, 0})[0] == 0x6627e8d5u, "usable at compile time");
}

TEST(CounterRng, FnvAndSplitmixAreTheStandardFunctions) {
  EXPECT_EQ(fnv1a64(""), 0xcbf29ce484222325ull);  // the FNV-1a 64-bit offset basis
  EXPECT_EQ(fnv1a64("a"), 0xaf63dc4c8601ec8cull);  // the published test vector
  EXPECT_EQ(splitmix64(0), 0xe220a8397b1dcdafull);  // the first output of splitmix64 seeded with 0
}

TEST(CounterRng, StreamsAreUniformAndDifferForEveryPartOfTheirKey) {
  const CounterStream base(0, "blk.q", 0, 0);
  const CounterStream others[] = {CounterStream(1, "blk.q", 0, 0), CounterStream(0, "blk.k", 0, 0), CounterStream(0, "blk.q", 1, 0),
                                  CounterStream(0, "blk.q", 0, 1)};
  constexpr int kDraws = 100000;
  double sum = 0, sum_sq = 0;
  int same[4] = {0, 0, 0, 0}, below_half = 0;
  for (int i = 0; i < kDraws; ++i) {
    const double u = base.uniform(static_cast<std::uint64_t>(i));
    ASSERT_GE(u, 0.0);
    ASSERT_LT(u, 1.0);
    EXPECT_EQ(u, CounterStream(0, "blk.q", 0, 0).uniform(static_cast<std::uint64_t>(i)));  // a pure function of the key
    sum += u;
    sum_sq += u * u;
    below_half += u < 0.5;
    for (int k = 0; k < 4; ++k) same[k] += (others[k].uniform(static_cast<std::uint64_t>(i)) < 0.5) == (u < 0.5);
  }
  // Mean 1/2 and variance 1/12 within 4 standard errors; a fair coin from u < 1/2; the coins of
  // streams keyed differently agree half the time (uncorrelated), within 4 sigma = 4 * 0.5 / sqrt(N).
  const double n = kDraws, sigma_coin = 0.5 / std::sqrt(n);
  EXPECT_NEAR(sum / n, 0.5, 4 * std::sqrt(1.0 / 12 / n));
  EXPECT_NEAR(sum_sq / n - (sum / n) * (sum / n), 1.0 / 12, 4 * std::sqrt(1.0 / 180 / n));
  EXPECT_NEAR(below_half / n, 0.5, 4 * sigma_coin);
  for (int k = 0; k < 4; ++k) EXPECT_NEAR(same[k] / n, 0.5, 4 * sigma_coin) << k;
}

}  // namespace
}  // namespace pwmerge
