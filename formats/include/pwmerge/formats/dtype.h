// pwmerge/formats/dtype.h — safetensors element types and float conversions.
//
// Contract
//  * Dtype names are the exact, case-sensitive safetensors strings ("F32", "BF16", ...).
//    parse_dtype returns std::nullopt for an unknown string; it never guesses.
//  * F64, F32, F16 and BF16 are "floating" dtypes: they convert to and from float/double with
//    round-to-nearest-even (NaN stays NaN, overflow goes to Inf as IEEE casts do). Every other
//    dtype is opaque to pwmerge and only ever copied byte for byte.
//  * Data is little-endian as in the file; readers use unaligned loads (memcpy), so mapped data
//    of third-party files needs no particular alignment.
#pragma once

#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>
#include <string_view>

namespace pwmerge {

enum class Dtype : std::uint8_t {
  kBOOL, kF4, kF6_E2M3, kF6_E3M2, kU8, kI8, kF8_E5M2, kF8_E4M3, kF8_E8M0, kF8_E4M3FNUZ,
  kF8_E5M2FNUZ, kI16, kU16, kF16, kBF16, kI32, kU32, kF32, kC64, kF64, kI64, kU64,
};

std::optional<Dtype> parse_dtype(std::string_view name);
std::string_view dtype_name(Dtype dtype);
// Bits per element (4 for F4, 6 for F6_*, 8..64 otherwise).
unsigned dtype_bits(Dtype dtype);
bool is_floating(Dtype dtype);  // F64, F32, F16, BF16

// Scalar conversions, round-to-nearest-even.
std::uint16_t float_to_bf16(float value);
float bf16_to_float(std::uint16_t bits);
std::uint16_t float_to_f16(float value);
float f16_to_float(std::uint16_t bits);

// Decode `count` elements of a floating dtype from little-endian bytes into `out`.
// Precondition (asserted): bytes.size() == count * element size, dtype floating.
void decode_to_float(Dtype dtype, std::span<const std::byte> bytes, std::span<float> out);
void decode_to_double(Dtype dtype, std::span<const std::byte> bytes, std::span<double> out);
// Encode floats into a floating dtype; out.size() == values.size() * element size.
void encode_from_float(Dtype dtype, std::span<const float> values, std::span<std::byte> out);

}  // namespace pwmerge
