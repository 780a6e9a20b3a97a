// pwmerge/formats/sha256.h — SHA-256 digests (OpenSSL libcrypto) for manifests.
#pragma once

#include <cstddef>
#include <memory>
#include <span>
#include <string>

namespace pwmerge {

class Sha256 {
 public:
  Sha256();
  ~Sha256();
  Sha256(const Sha256&) = delete;
  Sha256& operator=(const Sha256&) = delete;
  void update(std::span<const std::byte> bytes);
  void update(std::string_view text);
  std::string hex_digest();  // finalises; lower-case hex

 private:
  struct State;
  std::unique_ptr<State> state_;
};

std::string sha256_hex(std::span<const std::byte> bytes);
// Digest of a whole file, opened read-only and read through one buffer (no mapping).
std::string sha256_file(const std::string& path);

}  // namespace pwmerge
