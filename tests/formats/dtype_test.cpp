// Dtype names and sizes; bf16/f16 conversions checked against hand-computed bit patterns and
// against an independent nearest-value search over every representable value.
#include <pwmerge/formats/dtype.h>

#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

namespace pwmerge::test {
namespace {

float from_bits(std::uint32_t bits) { return std::bit_cast<float>(bits); }
std::uint32_t to_bits(float value) { return std::bit_cast<std::uint32_t>(value); }

bool is_f16_nan(std::uint16_t h) { return (h & 0x7C00u) == 0x7C00u && (h & 0x03FFu) != 0; }
bool is_bf16_nan(std::uint16_t h) { return (h & 0x7F80u) == 0x7F80u && (h & 0x007Fu) != 0; }

// The value of a half-precision bit pattern from the IEEE definition (independent of the
// library's bit manipulation): (-1)^s * 2^(e-15) * (1 + m/1024), subnormals 2^-14 * m/1024.
double f16_reference_value(std::uint16_t h) {
  const int sign = (h >> 15) & 1;
  const int exponent = (h >> 10) & 0x1F;
  const int mantissa = h & 0x3FF;
  double magnitude;
  if (exponent == 0) magnitude = std::ldexp(static_cast<double>(mantissa), -24);
  else if (exponent == 31) magnitude = mantissa ? std::numeric_limits<double>::quiet_NaN() : INFINITY;
  else magnitude = std::ldexp(1.0 + mantissa / 1024.0, exponent - 15);
  return sign ? -magnitude : magnitude;
}

// Same for bfloat16: 8 exponent bits (bias 127), 7 mantissa bits.
double bf16_reference_value(std::uint16_t h) {
  const int sign = (h >> 15) & 1;
  const int exponent = (h >> 7) & 0xFF;
  const int mantissa = h & 0x7F;
  double magnitude;
  if (exponent == 0) magnitude = std::ldexp(static_cast<double>(mantissa), -133);  // 2^-126 * m/128
  else if (exponent == 255) magnitude = mantissa ? std::numeric_limits<double>::quiet_NaN() : INFINITY;
  else magnitude = std::ldexp(1.0 + mantissa / 128.0, exponent - 127);
  return sign ? -magnitude : magnitude;
}

// ---------------------------------------------------------------------------------------------
// Names and sizes.

struct DtypeRow {
  Dtype dtype;
  const char* name;
  unsigned bits;
  bool floating;
};

// Written out from the safetensors format notes (formats.md section 1), not from dtype.cpp.
constexpr std::array<DtypeRow, 22> kAllDtypes{{
    {Dtype::kBOOL, "BOOL", 8, false},
    {Dtype::kF4, "F4", 4, false},
    {Dtype::kF6_E2M3, "F6_E2M3", 6, false},
    {Dtype::kF6_E3M2, "F6_E3M2", 6, false},
    {Dtype::kU8, "U8", 8, false},
    {Dtype::kI8, "I8", 8, false},
    {Dtype::kF8_E5M2, "F8_E5M2", 8, false},
    {Dtype::kF8_E4M3, "F8_E4M3", 8, false},
    {Dtype::kF8_E8M0, "F8_E8M0", 8, false},
    {Dtype::kF8_E4M3FNUZ, "F8_E4M3FNUZ", 8, false},
    {Dtype::kF8_E5M2FNUZ, "F8_E5M2FNUZ", 8, false},
    {Dtype::kI16, "I16", 16, false},
    {Dtype::kU16, "U16", 16, false},
    {Dtype::kF16, "F16", 16, true},
    {Dtype::kBF16, "BF16", 16, true},
    {Dtype::kI32, "I32", 32, false},
    {Dtype::kU32, "U32", 32, false},
    {Dtype::kF32, "F32", 32, true},
    {Dtype::kC64, "C64", 64, false},
    {Dtype::kF64, "F64", 64, true},
    {Dtype::kI64, "I64", 64, false},
    {Dtype::kU64, "U64", 64, false},
}};

TEST(Dtype, NamesBitsAndFloatingForAll22) {
  for (const auto& row : kAllDtypes) {
    SCOPED_TRACE(row.name);
    const auto parsed = parse_dtype(row.name);
    ASSERT_TRUE(parsed.has_value());
    EXPECT_EQ(*parsed, row.dtype);
    EXPECT_EQ(dtype_name(row.dtype), row.name);
    EXPECT_EQ(dtype_bits(row.dtype), row.bits);
    EXPECT_EQ(is_floating(row.dtype), row.floating);
  }
}

TEST(Dtype, EnumFollowsTheCratesAlignmentOrder) {
  // The reference writer orders tensors by this enum; it must list sizes non-decreasing.
  for (std::size_t i = 1; i < kAllDtypes.size(); ++i) {
    EXPECT_LT(static_cast<unsigned>(kAllDtypes[i - 1].dtype), static_cast<unsigned>(kAllDtypes[i].dtype));
    if (kAllDtypes[i - 1].bits >= 8 && kAllDtypes[i].bits >= 8) {
      EXPECT_LE(kAllDtypes[i - 1].bits, kAllDtypes[i].bits) << kAllDtypes[i].name;
    }
  }
}

TEST(Dtype, UnknownNamesAreRejected) {
  for (const char* name : {"f32", "bf16", "Bf16", "F32 ", " F32", "F", "F31", "F128", "FLOAT", "float32",
                           "I4", "U128", "F8_E4M3FN", "F8_e4m3", "bool", "C128", "", "__metadata__"}) {
    EXPECT_FALSE(parse_dtype(name).has_value()) << '"' << name << '"';
  }
  // An embedded NUL must not be cut off: "F32\0" is not "F32".
  EXPECT_FALSE(parse_dtype(std::string_view("F32\0", 4)).has_value());
}

// ---------------------------------------------------------------------------------------------
// bfloat16, hand-computed cases.

TEST(Bf16, ExactValues) {
  EXPECT_EQ(float_to_bf16(1.0f), 0x3F80);
  EXPECT_EQ(float_to_bf16(-2.0f), 0xC000);
  EXPECT_EQ(float_to_bf16(0.0f), 0x0000);
  EXPECT_EQ(bf16_to_float(0x3F80), 1.0f);
  EXPECT_EQ(bf16_to_float(0xC000), -2.0f);
  EXPECT_EQ(bf16_to_float(0x4049), 3.140625f);  // pi truncated to 8 significant bits
  // pi = 0x40490FDB: dropped half 0x0FDB is below 0x8000, so it rounds down.
  EXPECT_EQ(float_to_bf16(from_bits(0x40490FDBu)), 0x4049);
}

TEST(Bf16, HalfwayCasesRoundToEven) {
  // 1 + 2^-8 lies exactly between 0x3F80 (1.0, even) and 0x3F81: stays at the even 0x3F80.
  EXPECT_EQ(float_to_bf16(from_bits(0x3F808000u)), 0x3F80);
  EXPECT_EQ(float_to_bf16(1.00390625f), 0x3F80);
  // 1 + 3*2^-8 lies between 0x3F81 (odd) and 0x3F82 (even): goes up to 0x3F82.
  EXPECT_EQ(float_to_bf16(from_bits(0x3F818000u)), 0x3F82);
  EXPECT_EQ(float_to_bf16(1.01171875f), 0x3F82);
  // Negative halfway cases mirror the positive ones.
  EXPECT_EQ(float_to_bf16(from_bits(0xBF808000u)), 0xBF80);
  EXPECT_EQ(float_to_bf16(from_bits(0xBF818000u)), 0xBF82);
}

TEST(Bf16, JustAboveAndBelowHalfway) {
  EXPECT_EQ(float_to_bf16(from_bits(0x3F808001u)), 0x3F81);  // one float ulp above: up
  EXPECT_EQ(float_to_bf16(from_bits(0x3F807FFFu)), 0x3F80);  // one float ulp below: down
  EXPECT_EQ(float_to_bf16(from_bits(0x3F818001u)), 0x3F82);
  EXPECT_EQ(float_to_bf16(from_bits(0x3F817FFFu)), 0x3F81);
}

TEST(Bf16, MaxFiniteAndOverflow) {
  // Largest finite bf16: 0x7F7F = (2 - 2^-7) * 2^127.
  EXPECT_EQ(bf16_to_float(0x7F7F), std::ldexp(255.0f / 128.0f, 127));
  EXPECT_EQ(float_to_bf16(from_bits(0x7F7F0000u)), 0x7F7F);
  EXPECT_EQ(float_to_bf16(from_bits(0x7F7F7FFFu)), 0x7F7F);  // just below the midpoint to 2^128
  // The midpoint to 2^128 ties to the even neighbour, which is past the range: Inf.
  EXPECT_EQ(float_to_bf16(from_bits(0x7F7F8000u)), 0x7F80);
  EXPECT_EQ(float_to_bf16(std::numeric_limits<float>::max()), 0x7F80);
  EXPECT_EQ(float_to_bf16(-std::numeric_limits<float>::max()), 0xFF80);
}

TEST(Bf16, InfZeroAndNan) {
  EXPECT_EQ(float_to_bf16(INFINITY), 0x7F80);
  EXPECT_EQ(float_to_bf16(-INFINITY), 0xFF80);
  EXPECT_EQ(bf16_to_float(0x7F80), INFINITY);
  EXPECT_EQ(bf16_to_float(0xFF80), -INFINITY);

  EXPECT_EQ(float_to_bf16(-0.0f), 0x8000);
  EXPECT_TRUE(std::signbit(bf16_to_float(0x8000)));
  EXPECT_EQ(bf16_to_float(0x8000), 0.0f);

  EXPECT_TRUE(is_bf16_nan(float_to_bf16(std::numeric_limits<float>::quiet_NaN())));
  EXPECT_TRUE(std::isnan(bf16_to_float(float_to_bf16(std::numeric_limits<float>::quiet_NaN()))));
  // A NaN whose payload is only in the 16 dropped bits: truncation would give Inf (0x7F80).
  EXPECT_TRUE(is_bf16_nan(float_to_bf16(from_bits(0x7F800001u))));
  EXPECT_TRUE(is_bf16_nan(float_to_bf16(from_bits(0xFF800001u))));
  EXPECT_EQ(float_to_bf16(from_bits(0xFF800001u)) & 0x8000u, 0x8000u);  // sign kept
  // A NaN that rounding would carry into the sign bit must not become -0 or anything else.
  EXPECT_TRUE(is_bf16_nan(float_to_bf16(from_bits(0x7FFFFFFFu))));
  EXPECT_EQ(float_to_bf16(from_bits(0x7FFFFFFFu)) & 0x8000u, 0u);
}

TEST(Bf16, Subnormals) {
  // bf16 shares float's exponent range: its subnormals are float subnormals with 7 mantissa bits.
  EXPECT_EQ(bf16_to_float(0x0001), std::ldexp(1.0f, -133));
  EXPECT_EQ(float_to_bf16(std::ldexp(1.0f, -133)), 0x0001);
  EXPECT_EQ(float_to_bf16(from_bits(0x00008000u)), 0x0000);  // halfway to 0x0001: to even (0)
  EXPECT_EQ(float_to_bf16(from_bits(0x00008001u)), 0x0001);
  EXPECT_EQ(float_to_bf16(from_bits(0x00018000u)), 0x0002);  // halfway 1..2: to even (2)
  EXPECT_EQ(float_to_bf16(from_bits(0x007F8000u)), 0x0080);  // largest subnormal rounds into 2^-126
  EXPECT_EQ(bf16_to_float(0x0080), std::numeric_limits<float>::min());
}

// ---------------------------------------------------------------------------------------------
// half precision, hand-computed cases.

TEST(F16, ExactValues) {
  EXPECT_EQ(float_to_f16(1.0f), 0x3C00);
  EXPECT_EQ(float_to_f16(-2.0f), 0xC000);
  EXPECT_EQ(float_to_f16(0.5f), 0x3800);
  EXPECT_EQ(float_to_f16(0.0f), 0x0000);
  EXPECT_EQ(f16_to_float(0x3C00), 1.0f);
  EXPECT_EQ(f16_to_float(0xC000), -2.0f);
  EXPECT_EQ(f16_to_float(0x3555), 0.333251953125f);
  // 0.1f = 0x3DCCCCCD -> nearest half is 0x2E66 = 0.0999755859375.
  EXPECT_EQ(float_to_f16(0.1f), 0x2E66);
  EXPECT_EQ(f16_to_float(0x2E66), 0.0999755859375f);
}

TEST(F16, HalfwayCasesRoundToEven) {
  // Between 1.0 (0x3C00, even) and 1 + 2^-10 (0x3C01): stays at 1.0.
  EXPECT_EQ(float_to_f16(1.0f + 0x1p-11f), 0x3C00);
  // Between 0x3C01 (odd) and 0x3C02 (even): goes up.
  EXPECT_EQ(float_to_f16(1.0f + 3 * 0x1p-11f), 0x3C02);
  // Carry out of the mantissa into the exponent: 2047.5 between 2047 (0x67FF) and 2048 (0x6800).
  EXPECT_EQ(float_to_f16(2047.5f), 0x6800);
  // 2046.5 between 2046 (0x67FE, even) and 2047: down.
  EXPECT_EQ(float_to_f16(2046.5f), 0x67FE);
  EXPECT_EQ(float_to_f16(-(1.0f + 3 * 0x1p-11f)), 0xBC02);
}

TEST(F16, JustAboveAndBelowHalfway) {
  const float mid = 1.0f + 0x1p-11f;
  EXPECT_EQ(float_to_f16(std::nextafter(mid, 2.0f)), 0x3C01);
  EXPECT_EQ(float_to_f16(std::nextafter(mid, 0.0f)), 0x3C00);
  const float mid_odd = 1.0f + 3 * 0x1p-11f;
  EXPECT_EQ(float_to_f16(std::nextafter(mid_odd, 2.0f)), 0x3C02);
  EXPECT_EQ(float_to_f16(std::nextafter(mid_odd, 0.0f)), 0x3C01);
}

TEST(F16, MaxFiniteAndOverflow) {
  EXPECT_EQ(f16_to_float(0x7BFF), 65504.0f);
  EXPECT_EQ(float_to_f16(65504.0f), 0x7BFF);
  EXPECT_EQ(float_to_f16(65519.0f), 0x7BFF);                        // below the midpoint 65520
  EXPECT_EQ(float_to_f16(std::nextafter(65520.0f, 0.0f)), 0x7BFF);
  EXPECT_EQ(float_to_f16(65520.0f), 0x7C00);  // midpoint; the even neighbour 65536 overflows
  EXPECT_EQ(float_to_f16(65536.0f), 0x7C00);
  EXPECT_EQ(float_to_f16(1e10f), 0x7C00);
  EXPECT_EQ(float_to_f16(std::numeric_limits<float>::max()), 0x7C00);
  EXPECT_EQ(float_to_f16(-65520.0f), 0xFC00);
  EXPECT_EQ(float_to_f16(-65519.0f), 0xFBFF);
}

TEST(F16, Subnormals) {
  // Smallest subnormal 2^-24.
  EXPECT_EQ(f16_to_float(0x0001), 0x1p-24f);
  EXPECT_EQ(float_to_f16(0x1p-24f), 0x0001);
  EXPECT_EQ(float_to_f16(-0x1p-24f), 0x8001);
  // 2^-25 is halfway between 0 and 2^-24: ties to even -> 0.
  EXPECT_EQ(float_to_f16(0x1p-25f), 0x0000);
  EXPECT_EQ(float_to_f16(std::nextafter(0x1p-25f, 1.0f)), 0x0001);
  EXPECT_EQ(float_to_f16(0x1p-26f), 0x0000);
  EXPECT_EQ(float_to_f16(-0x1p-26f), 0x8000);  // underflow keeps the sign
  // 3 * 2^-25 between 0x0001 (odd) and 0x0002 (even): up.
  EXPECT_EQ(float_to_f16(3 * 0x1p-25f), 0x0002);
  // Largest subnormal 1023 * 2^-24 and smallest normal 2^-14.
  EXPECT_EQ(f16_to_float(0x03FF), 1023 * 0x1p-24f);
  EXPECT_EQ(f16_to_float(0x0400), 0x1p-14f);
  EXPECT_EQ(float_to_f16(1023 * 0x1p-24f), 0x03FF);
  EXPECT_EQ(float_to_f16(0x1p-14f), 0x0400);
  // Halfway between them (1023.5 * 2^-24): 0x03FF is odd, so it rounds into the normal range.
  EXPECT_EQ(float_to_f16(1023.5f * 0x1p-24f), 0x0400);
  EXPECT_EQ(float_to_f16(std::nextafter(1023.5f * 0x1p-24f, 0.0f)), 0x03FF);
  // 1022.5 * 2^-24: between 0x03FE (even) and 0x03FF: down.
  EXPECT_EQ(float_to_f16(1022.5f * 0x1p-24f), 0x03FE);
  // Float subnormals are far below half's range.
  EXPECT_EQ(float_to_f16(std::numeric_limits<float>::denorm_min()), 0x0000);
}

TEST(F16, InfZeroAndNan) {
  EXPECT_EQ(float_to_f16(INFINITY), 0x7C00);
  EXPECT_EQ(float_to_f16(-INFINITY), 0xFC00);
  EXPECT_EQ(f16_to_float(0x7C00), INFINITY);
  EXPECT_EQ(f16_to_float(0xFC00), -INFINITY);
  EXPECT_EQ(float_to_f16(-0.0f), 0x8000);
  EXPECT_TRUE(std::signbit(f16_to_float(0x8000)));
  EXPECT_EQ(f16_to_float(0x8000), 0.0f);
  EXPECT_TRUE(is_f16_nan(float_to_f16(std::numeric_limits<float>::quiet_NaN())));
  // Payload only in the dropped low bits must still give a NaN, not Inf.
  EXPECT_TRUE(is_f16_nan(float_to_f16(from_bits(0x7F800001u))));
  EXPECT_TRUE(is_f16_nan(float_to_f16(from_bits(0xFF800001u))));
  EXPECT_EQ(float_to_f16(from_bits(0xFF800001u)) & 0x8000u, 0x8000u);
  EXPECT_TRUE(std::isnan(f16_to_float(0x7C01)));
  EXPECT_TRUE(std::isnan(f16_to_float(0xFE00)));
}

// ---------------------------------------------------------------------------------------------
// Exhaustive checks over all 65536 bit patterns.

TEST(F16, EveryPatternDecodesExactlyAndReencodesToItself) {
  for (std::uint32_t i = 0; i <= 0xFFFF; ++i) {
    const auto h = static_cast<std::uint16_t>(i);
    const float f = f16_to_float(h);
    const double expected = f16_reference_value(h);
    if (is_f16_nan(h)) {
      ASSERT_TRUE(std::isnan(f)) << std::hex << i;
      ASSERT_TRUE(is_f16_nan(float_to_f16(f))) << std::hex << i;
      ASSERT_EQ(std::signbit(f), (h & 0x8000u) != 0) << std::hex << i;
      continue;
    }
    ASSERT_EQ(static_cast<double>(f), expected) << std::hex << i;
    ASSERT_EQ(std::signbit(f), (h & 0x8000u) != 0) << std::hex << i;
    ASSERT_EQ(float_to_f16(f), h) << std::hex << i;
  }
}

TEST(Bf16, EveryPatternDecodesExactlyAndReencodesToItself) {
  for (std::uint32_t i = 0; i <= 0xFFFF; ++i) {
    const auto h = static_cast<std::uint16_t>(i);
    const float f = bf16_to_float(h);
    if (is_bf16_nan(h)) {
      ASSERT_TRUE(std::isnan(f)) << std::hex << i;
      ASSERT_TRUE(is_bf16_nan(float_to_bf16(f))) << std::hex << i;
      continue;
    }
    ASSERT_EQ(static_cast<double>(f), bf16_reference_value(h)) << std::hex << i;
    ASSERT_EQ(std::signbit(f), (h & 0x8000u) != 0) << std::hex << i;
    ASSERT_EQ(float_to_bf16(f), h) << std::hex << i;
  }
}

// For every pair of neighbouring positive finite values (and the pair max-finite / the first
// value past the range), the exact midpoint must round to the even pattern, and one float ulp
// either side of it to the nearer neighbour. Midpoints need one bit more than the format, so
// they are exact floats. Negative values mirror positive ones.
template <typename Encode, typename Decode>
void check_all_midpoints(Encode encode, Decode decode, std::uint16_t inf_bits, int overflow_exponent) {
  for (std::uint32_t lo = 0; lo < inf_bits; ++lo) {
    const std::uint32_t hi = lo + 1;
    const double lo_value = decode(static_cast<std::uint16_t>(lo));
    // The value of `hi` as if the exponent were unbounded (for hi == Inf it is 2^max).
    const double hi_value = hi == inf_bits ? std::ldexp(1.0, overflow_exponent) : decode(static_cast<std::uint16_t>(hi));
    const double mid_d = (lo_value + hi_value) / 2;
    const auto mid = static_cast<float>(mid_d);
    ASSERT_EQ(static_cast<double>(mid), mid_d) << std::hex << lo;
    const auto even = static_cast<std::uint16_t>((lo & 1u) ? hi : lo);
    ASSERT_EQ(encode(mid), even) << "midpoint above " << std::hex << lo;
    ASSERT_EQ(encode(-mid), even | 0x8000u) << "midpoint below -" << std::hex << lo;
    ASSERT_EQ(encode(std::nextafter(mid, INFINITY)), hi) << "above midpoint " << std::hex << lo;
    ASSERT_EQ(encode(std::nextafter(mid, 0.0f)), lo) << "below midpoint " << std::hex << lo;
  }
}

TEST(F16, EveryMidpointRoundsToEven) {
  check_all_midpoints(float_to_f16, f16_reference_value, 0x7C00, 16);
}

TEST(Bf16, EveryMidpointRoundsToEven) {
  check_all_midpoints(float_to_bf16, bf16_reference_value, 0x7F80, 128);
}

// An independent round-to-nearest-even over a sorted table of every positive finite half value,
// compared with float_to_f16 on a spread of float bit patterns covering the whole half range.
TEST(F16, NearestValueSearchAgreesOnASpreadOfFloats) {
  std::vector<double> values;  // values[i] = value of bit pattern i, i < 0x7C00
  for (std::uint32_t i = 0; i < 0x7C00; ++i) values.push_back(f16_reference_value(static_cast<std::uint16_t>(i)));
  auto reference = [&](float x) -> std::uint16_t {
    const double ax = std::fabs(static_cast<double>(x));
    const std::uint16_t sign = std::signbit(x) ? 0x8000 : 0;
    if (ax >= 65520.0) return sign | 0x7C00;
    const auto it = std::upper_bound(values.begin(), values.end(), ax);  // first value > ax
    const auto hi = static_cast<std::uint32_t>(it - values.begin());
    if (hi == 0) return sign;
    const std::uint32_t lo = hi - 1;
    if (hi == values.size()) return static_cast<std::uint16_t>(sign | lo);
    const double dlo = ax - values[lo], dhi = values[hi] - ax;
    const std::uint32_t pick = dlo < dhi ? lo : dhi < dlo ? hi : ((lo & 1u) ? hi : lo);
    return static_cast<std::uint16_t>(sign | pick);
  };
  // 0x33000000 = 2^-25 (below it everything is 0) .. 0x47800000 = 65536 (Inf), and a bit beyond.
  for (std::uint32_t bits = 0x32F00000u; bits < 0x47900000u; bits += 331) {
    const float x = from_bits(bits);
    ASSERT_EQ(float_to_f16(x), reference(x)) << std::hex << bits;
    ASSERT_EQ(float_to_f16(-x), reference(-x)) << std::hex << bits;
  }
}

// ---------------------------------------------------------------------------------------------
// Buffer conversions: little-endian layout and round trips for the four floating dtypes.

std::vector<std::uint8_t> as_u8(const std::vector<std::byte>& bytes) {
  std::vector<std::uint8_t> out(bytes.size());
  std::memcpy(out.data(), bytes.data(), bytes.size());
  return out;
}

TEST(DtypeBuffers, LittleEndianLayout) {
  const std::vector<float> one{1.0f, -2.0f};
  std::vector<std::byte> f16(4), bf16(4), f32(8), f64(16);
  encode_from_float(Dtype::kF16, one, f16);
  encode_from_float(Dtype::kBF16, one, bf16);
  encode_from_float(Dtype::kF32, one, f32);
  encode_from_float(Dtype::kF64, one, f64);
  EXPECT_EQ(as_u8(f16), (std::vector<std::uint8_t>{0x00, 0x3C, 0x00, 0xC0}));
  EXPECT_EQ(as_u8(bf16), (std::vector<std::uint8_t>{0x80, 0x3F, 0x00, 0xC0}));
  EXPECT_EQ(as_u8(f32), (std::vector<std::uint8_t>{0x00, 0x00, 0x80, 0x3F, 0x00, 0x00, 0x00, 0xC0}));
  EXPECT_EQ(as_u8(f64), (std::vector<std::uint8_t>{0, 0, 0, 0, 0, 0, 0xF0, 0x3F, 0, 0, 0, 0, 0, 0, 0x00, 0xC0}));
}

TEST(DtypeBuffers, DecodeFromUnalignedBytes) {
  // A buffer offset by one byte: readers must not assume alignment.
  std::vector<std::byte> raw(1 + 3 * 8);
  const double values[3] = {0.1, -0.5, 5e-324};
  std::memcpy(raw.data() + 1, values, sizeof values);
  std::vector<double> out(3);
  decode_to_double(Dtype::kF64, std::span<const std::byte>(raw).subspan(1), out);
  EXPECT_EQ(out[0], 0.1);  // F64 -> double keeps every bit
  EXPECT_EQ(out[1], -0.5);
  EXPECT_EQ(out[2], 5e-324);
  std::vector<float> out_f(3);
  decode_to_float(Dtype::kF64, std::span<const std::byte>(raw).subspan(1), out_f);
  EXPECT_EQ(out_f[0], 0.1f);  // rounded to nearest float
  EXPECT_EQ(out_f[1], -0.5f);
  EXPECT_EQ(out_f[2], 0.0f);  // below float's range: rounds to zero
}

TEST(DtypeBuffers, RoundTripsForAllFourFloatingDtypes) {
  // Values exactly representable in every one of the four formats survive unchanged.
  const std::vector<float> exact{0.0f, -0.0f, 1.0f, -1.5f, 0.375f, 256.0f, -0x1p-14f, 0.5f,
                                 INFINITY, -INFINITY, 3.0f, 0.0078125f};
  for (const Dtype dtype : {Dtype::kF32, Dtype::kF64, Dtype::kF16, Dtype::kBF16}) {
    SCOPED_TRACE(std::string(dtype_name(dtype)));
    std::vector<std::byte> bytes(exact.size() * dtype_bits(dtype) / 8);
    encode_from_float(dtype, exact, bytes);
    std::vector<float> back(exact.size());
    decode_to_float(dtype, bytes, back);
    std::vector<double> back_d(exact.size());
    decode_to_double(dtype, bytes, back_d);
    for (std::size_t i = 0; i < exact.size(); ++i) {
      EXPECT_EQ(to_bits(back[i]), to_bits(exact[i])) << i;
      EXPECT_EQ(back_d[i], static_cast<double>(exact[i])) << i;
      EXPECT_EQ(std::signbit(back_d[i]), std::signbit(exact[i])) << i;
    }
  }
  // F32 and F64 keep every float, including subnormals, extremes and NaN.
  const std::vector<float> hard{std::numeric_limits<float>::denorm_min(), std::numeric_limits<float>::max(),
                                -std::numeric_limits<float>::min(), 0.1f, from_bits(0x7FC12345u)};
  for (const Dtype dtype : {Dtype::kF32, Dtype::kF64}) {
    std::vector<std::byte> bytes(hard.size() * dtype_bits(dtype) / 8);
    encode_from_float(dtype, hard, bytes);
    std::vector<float> back(hard.size());
    decode_to_float(dtype, bytes, back);
    for (std::size_t i = 0; i < hard.size() - 1; ++i) EXPECT_EQ(to_bits(back[i]), to_bits(hard[i])) << i;
    EXPECT_TRUE(std::isnan(back.back()));
  }
  // Half and bfloat16 round: decode(encode(x)) is the nearest representable value.
  const std::vector<float> inexact{0.1f, 1.0f + 0x1p-11f, 65519.0f, 1e-8f};
  {
    std::vector<std::byte> bytes(inexact.size() * 2);
    encode_from_float(Dtype::kF16, inexact, bytes);
    std::vector<float> back(inexact.size());
    decode_to_float(Dtype::kF16, bytes, back);
    EXPECT_EQ(back[0], 0.0999755859375f);
    EXPECT_EQ(back[1], 1.0f);
    EXPECT_EQ(back[2], 65504.0f);
    EXPECT_EQ(back[3], 0.0f);  // 1e-8 < 2^-25: underflows to zero
  }
  {
    std::vector<std::byte> bytes(inexact.size() * 2);
    encode_from_float(Dtype::kBF16, inexact, bytes);
    std::vector<float> back(inexact.size());
    decode_to_float(Dtype::kBF16, bytes, back);
    EXPECT_EQ(back[0], 0.10009765625f);  // 0x3DCD
    EXPECT_EQ(back[1], 1.0f);
    EXPECT_EQ(back[2], 65536.0f);        // 0x4780: bf16 keeps only 8 significant bits
    EXPECT_EQ(to_bits(back[3]), 0x322C0000u);  // 1e-8 = 0x322BCC77 rounds up to 0x322C
  }
}

TEST(DtypeBuffers, EmptyBuffers) {
  std::vector<float> none;
  std::vector<std::byte> no_bytes;
  for (const Dtype dtype : {Dtype::kF32, Dtype::kF64, Dtype::kF16, Dtype::kBF16}) {
    encode_from_float(dtype, none, no_bytes);
    decode_to_float(dtype, no_bytes, none);
  }
  SUCCEED();
}

}  // namespace
}  // namespace pwmerge::test
