#include <pwmerge/formats/dtype.h>

#include <pwmerge/error.h>

#include <array>
#include <bit>
#include <cmath>
#include <cstring>

namespace pwmerge {
namespace {

struct DtypeInfo {
  Dtype dtype;
  std::string_view name;
  unsigned bits;
};

constexpr std::array<DtypeInfo, 22> kDtypes{{
    {Dtype::kBOOL, "BOOL", 8},         {Dtype::kF4, "F4", 4},
    {Dtype::kF6_E2M3, "F6_E2M3", 6},   {Dtype::kF6_E3M2, "F6_E3M2", 6},
    {Dtype::kU8, "U8", 8},             {Dtype::kI8, "I8", 8},
    {Dtype::kF8_E5M2, "F8_E5M2", 8},   {Dtype::kF8_E4M3, "F8_E4M3", 8},
    {Dtype::kF8_E8M0, "F8_E8M0", 8},   {Dtype::kF8_E4M3FNUZ, "F8_E4M3FNUZ", 8},
    {Dtype::kF8_E5M2FNUZ, "F8_E5M2FNUZ", 8}, {Dtype::kI16, "I16", 16},
    {Dtype::kU16, "U16", 16},          {Dtype::kF16, "F16", 16},
    {Dtype::kBF16, "BF16", 16},        {Dtype::kI32, "I32", 32},
    {Dtype::kU32, "U32", 32},          {Dtype::kF32, "F32", 32},
    {Dtype::kC64, "C64", 64},          {Dtype::kF64, "F64", 64},
    {Dtype::kI64, "I64", 64},          {Dtype::kU64, "U64", 64},
}};

const DtypeInfo& info(Dtype dtype) { return kDtypes[static_cast<std::size_t>(dtype)]; }

template <typename T>
T load(const std::byte* p) {
  T value;
  std::memcpy(&value, p, sizeof(T));
  return value;
}
template <typename T>
void store(std::byte* p, T value) {
  std::memcpy(p, &value, sizeof(T));
}

// The scalar bf16 conversions, defined here so the bulk loops below inline them.
inline std::uint16_t bf16_bits_of(float value) {
  const auto bits = std::bit_cast<std::uint32_t>(value);
  // Round to nearest, ties to even: add 0x7FFF plus the lowest kept bit, then truncate. NaN
  // (which the addition could carry into the sign) becomes a quiet NaN instead. Written as a
  // select, not a branch, so encoding loops vectorise.
  const std::uint32_t rounding = 0x7FFFu + ((bits >> 16) & 1u);
  const auto rounded = static_cast<std::uint16_t>((bits + rounding) >> 16);
  const auto quiet_nan = static_cast<std::uint16_t>((bits >> 16) | 0x0040u);
  return (bits & 0x7FFFFFFFu) > 0x7F800000u ? quiet_nan : rounded;
}
inline float float_of_bf16(std::uint16_t bits) { return std::bit_cast<float>(static_cast<std::uint32_t>(bits) << 16); }

// The bulk bf16 encoder (about 12% of a sweep's samples when it was a call per element) is
// compiled for AVX-512, AVX2 and the baseline and picked at load time (GCC's target_clones, an
// ifunc): integer operations only, so every version gives the same bits, and the default build
// stays portable (no -march). Decoding is a shift bound by memory bandwidth; the baseline's
// loop keeps up.
__attribute__((target_clones("avx512f", "avx2", "default"))) void encode_bf16(const float* values, std::byte* out, std::size_t n) {
  for (std::size_t i = 0; i < n; ++i) store<std::uint16_t>(out + 2 * i, bf16_bits_of(values[i]));
}

template <typename Out>
void decode(Dtype dtype, std::span<const std::byte> bytes, std::span<Out> out) {
  PWM_ASSERT(is_floating(dtype));
  PWM_ASSERT(bytes.size() == out.size() * (dtype_bits(dtype) / 8));
  const std::byte* p = bytes.data();
  const std::size_t n = out.size();
  switch (dtype) {
    case Dtype::kF32:
      for (std::size_t i = 0; i < n; ++i) out[i] = static_cast<Out>(load<float>(p + 4 * i));
      break;
    case Dtype::kF64:
      for (std::size_t i = 0; i < n; ++i) out[i] = static_cast<Out>(load<double>(p + 8 * i));
      break;
    case Dtype::kBF16:
      for (std::size_t i = 0; i < n; ++i) out[i] = float_of_bf16(load<std::uint16_t>(p + 2 * i));
      break;
    case Dtype::kF16:
      for (std::size_t i = 0; i < n; ++i) out[i] = f16_to_float(load<std::uint16_t>(p + 2 * i));
      break;
    default:
      PWM_ASSERT(false);
  }
}

}  // namespace

std::optional<Dtype> parse_dtype(std::string_view name) {
  for (const auto& d : kDtypes)
    if (d.name == name) return d.dtype;
  return std::nullopt;
}
std::string_view dtype_name(Dtype dtype) { return info(dtype).name; }
unsigned dtype_bits(Dtype dtype) { return info(dtype).bits; }
bool is_floating(Dtype dtype) {
  return dtype == Dtype::kF32 || dtype == Dtype::kF64 || dtype == Dtype::kF16 ||
         dtype == Dtype::kBF16;
}

std::uint16_t float_to_bf16(float value) { return bf16_bits_of(value); }
float bf16_to_float(std::uint16_t bits) { return float_of_bf16(bits); }

std::uint16_t float_to_f16(float value) {
  const auto bits = std::bit_cast<std::uint32_t>(value);
  const std::uint32_t sign = (bits >> 16) & 0x8000u;
  const std::uint32_t abs = bits & 0x7FFFFFFFu;
  if (abs > 0x7F800000u) return static_cast<std::uint16_t>(sign | 0x7E00u);  // NaN
  if (abs >= 0x477FF000u) return static_cast<std::uint16_t>(sign | 0x7C00u);  // rounds to Inf
  if (abs < 0x38800000u) {
    // Result is subnormal (or zero) in half precision: value = mantissa * 2^-24.
    // Adding 0.5 in float arithmetic at exponent 2^-1 performs the RNE shift exactly.
    const float magnitude = std::bit_cast<float>(abs);
    const float shifted = magnitude + 0.5f;  // 0.5 has ulp 2^-24 in float
    return static_cast<std::uint16_t>(sign | (std::bit_cast<std::uint32_t>(shifted) - 0x3F000000u));
  }
  // Normal: rebias the exponent (127 -> 15) and round the 13 dropped mantissa bits to even.
  const std::uint32_t rebased = abs - 0x38000000u;
  const std::uint32_t rounded = rebased + 0x0FFFu + ((rebased >> 13) & 1u);
  return static_cast<std::uint16_t>(sign | (rounded >> 13));
}

float f16_to_float(std::uint16_t h) {
  const std::uint32_t sign = static_cast<std::uint32_t>(h & 0x8000u) << 16;
  const std::uint32_t exponent = (h >> 10) & 0x1Fu;
  const std::uint32_t mantissa = h & 0x3FFu;
  if (exponent == 0) {
    // Zero or subnormal: mantissa * 2^-24, exact in float.
    const float magnitude = static_cast<float>(mantissa) * 0x1p-24f;
    return sign ? -magnitude : magnitude;
  }
  if (exponent == 0x1F) return std::bit_cast<float>(sign | 0x7F800000u | (mantissa << 13));
  return std::bit_cast<float>(sign | ((exponent + 112u) << 23) | (mantissa << 13));
}

void decode_to_float(Dtype dtype, std::span<const std::byte> bytes, std::span<float> out) {
  decode(dtype, bytes, out);
}
void decode_to_double(Dtype dtype, std::span<const std::byte> bytes, std::span<double> out) {
  decode(dtype, bytes, out);
}

void encode_from_float(Dtype dtype, std::span<const float> values, std::span<std::byte> out) {
  PWM_ASSERT(is_floating(dtype));
  PWM_ASSERT(out.size() == values.size() * (dtype_bits(dtype) / 8));
  std::byte* p = out.data();
  const std::size_t n = values.size();
  switch (dtype) {
    case Dtype::kF32:
      if (n != 0) std::memcpy(p, values.data(), n * 4);  // empty spans may hold nullptr
      break;
    case Dtype::kF64:
      for (std::size_t i = 0; i < n; ++i) store<double>(p + 8 * i, values[i]);
      break;
    case Dtype::kBF16:
      encode_bf16(values.data(), p, n);
      break;
    case Dtype::kF16:
      for (std::size_t i = 0; i < n; ++i) store<std::uint16_t>(p + 2 * i, float_to_f16(values[i]));
      break;
    default:
      PWM_ASSERT(false);
  }
}

}  // namespace pwmerge
