#include <pwmerge/formats/sha256.h>

#include <pwmerge/cancel.h>
#include <pwmerge/error.h>

#include <cerrno>
#include <cstring>
#include <memory>
#include <vector>
#include <fcntl.h>
#include <unistd.h>

#include "sha256_fd.h"
#include "unique_fd.h"

#include <openssl/evp.h>

namespace pwmerge {

struct Sha256::State {
  EVP_MD_CTX* ctx = nullptr;
  ~State() { EVP_MD_CTX_free(ctx); }
};

Sha256::Sha256() : state_(std::make_unique<State>()) {
  state_->ctx = EVP_MD_CTX_new();
  PWM_ASSERT(state_->ctx && EVP_DigestInit_ex(state_->ctx, EVP_sha256(), nullptr) == 1);
}
Sha256::~Sha256() = default;

void Sha256::update(std::span<const std::byte> bytes) {
  PWM_ASSERT(EVP_DigestUpdate(state_->ctx, bytes.data(), bytes.size()) == 1);
}
void Sha256::update(std::string_view text) {
  update(std::span<const std::byte>(reinterpret_cast<const std::byte*>(text.data()), text.size()));
}

std::string Sha256::hex_digest() {
  unsigned char digest[EVP_MAX_MD_SIZE];
  unsigned int length = 0;
  PWM_ASSERT(EVP_DigestFinal_ex(state_->ctx, digest, &length) == 1);
  static constexpr char kHex[] = "0123456789abcdef";
  std::string hex;
  for (unsigned i = 0; i < length; ++i) {
    hex += kHex[digest[i] >> 4];
    hex += kHex[digest[i] & 15];
  }
  return hex;
}

std::string sha256_hex(std::span<const std::byte> bytes) {
  Sha256 h;
  h.update(bytes);
  return h.hex_digest();
}

namespace detail {

std::string sha256_fd(int fd, const std::string& path) {
  // Plain reads through one buffer rather than a mapping: hashing a multi-GB checkpoint must
  // not grow the resident set.
  ::posix_fadvise(fd, 0, 0, POSIX_FADV_SEQUENTIAL);
  // 1 MiB, not zero-filled: small enough to stay in cache between the read's copy and the hash.
  constexpr std::size_t kChunk = 1 << 20;
  const std::unique_ptr<std::byte[]> buffer(new std::byte[kChunk]);
  Sha256 h;
  for (;;) {
    throw_if_cancelled();
    const ssize_t n = ::read(fd, buffer.get(), kChunk);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) throw_error(ErrorCategory::kIo, path, std::string("read failed: ") + std::strerror(errno));
    if (n == 0) break;
    h.update(std::span<const std::byte>(buffer.get(), static_cast<std::size_t>(n)));
  }
  return h.hex_digest();
}

}  // namespace detail

std::string sha256_file(const std::string& path) {
  const detail::UniqueFd fd(::open(path.c_str(), O_RDONLY | O_CLOEXEC));
  if (fd.fd < 0) throw_error(ErrorCategory::kIo, path, std::string("cannot open for reading: ") + std::strerror(errno));
  return detail::sha256_fd(fd.fd, path);
}

}  // namespace pwmerge
