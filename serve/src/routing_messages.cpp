#include <pwmerge/routing_messages.h>

#include <pwmerge/error.h>

#include <climits>
#include <limits>
#include <set>

namespace pwmerge {
namespace {

constexpr const char* kContextType = "pwmerge_lcm.routing_context_t";

// Errors name the message field: "routing_context_t.num_values is 11 but ...".
std::string field_detail(const std::string& field, const std::string& detail) {
  return field.empty() ? detail : "routing_context_t." + field + " " + detail;
}
[[noreturn]] void format_error(const std::string& field, const std::string& detail) {
  throw_error(ErrorCategory::kFormat, "", field_detail(field, detail));
}
[[noreturn]] void shape_error(const std::string& field, const std::string& detail) {
  throw_error(ErrorCategory::kShape, "", field_detail(field, detail));
}

// Walks LCM's wire format (big-endian integers, strings as int32 length incl. NUL + bytes)
// only far enough to check each length prefix against the bytes that remain.
class WireScan {
 public:
  WireScan(const void* data, std::size_t size) : p_(static_cast<const unsigned char*>(data)), left_(size) {}
  std::size_t left() const { return left_; }
  std::int64_t integer(std::size_t bytes, const char* field) {
    need(bytes, field);
    std::uint64_t v = 0;
    for (std::size_t i = 0; i < bytes; ++i) v = (v << 8) | p_[i];
    advance(bytes);
    // Sign-extend the int32 fields.
    if (bytes == 4) return static_cast<std::int32_t>(static_cast<std::uint32_t>(v));
    return static_cast<std::int64_t>(v);
  }
  void skip(std::size_t bytes, const char* field) {
    need(bytes, field);
    advance(bytes);
  }
  // A count of elements of `element_bytes` each, not more than the remaining bytes can hold.
  std::size_t count(std::int64_t n, std::size_t element_bytes, const char* field) {
    if (n < 0 || static_cast<std::uint64_t>(n) > left_ / element_bytes)
      format_error(field, "count " + std::to_string(n) + " does not fit the " + std::to_string(left_) + " bytes left in the message");
    return static_cast<std::size_t>(n);
  }

 private:
  void need(std::size_t bytes, const char* field) {
    if (bytes > left_) format_error(field, "message ends " + std::to_string(bytes - left_) + " bytes too early");
  }
  void advance(std::size_t bytes) {
    p_ += bytes;
    left_ -= bytes;
  }
  const unsigned char* p_;
  std::size_t left_;
};

}  // namespace

pwmerge_lcm::routing_context_t decode_context(const void* data, std::size_t size) {
  if (size > static_cast<std::size_t>(INT_MAX)) format_error("", "message of " + std::to_string(size) + " bytes exceeds LCM's 2 GiB limit");
  WireScan scan(data, size);
  if (scan.integer(8, "fingerprint") != pwmerge_lcm::routing_context_t::getHash())
    format_error("fingerprint", std::string("the message is not a ") + kContextType + " (type fingerprint differs)");
  scan.skip(8, "episode_id");
  // Each name takes at least 5 bytes: its length and the terminating NUL.
  const std::size_t layers = scan.count(scan.integer(4, "num_layers"), 5, "num_layers");
  for (std::size_t l = 0; l < layers; ++l) {
    const std::int64_t length = scan.integer(4, "layer_names");
    if (length < 1) format_error("layer_names", "string length " + std::to_string(length) + " (must be >= 1, NUL included)");
    scan.skip(static_cast<std::size_t>(length), "layer_names");
  }
  scan.skip(4, "tokens");
  scan.skip(4, "width");
  scan.skip(4 * scan.count(scan.integer(8, "num_values"), 4, "num_values"), "values");
  scan.skip(scan.count(scan.integer(4, "num_mask"), 1, "num_mask"), "mask");

  pwmerge_lcm::routing_context_t message;
  if (message.decode(data, 0, static_cast<int>(size)) < 0) format_error("", std::string("the bytes do not decode as a ") + kContextType);
  return message;
}

std::int64_t peek_episode_id(const void* data, std::size_t size) {
  if (size < 16) return kUnknownEpisode;
  WireScan scan(data, size);
  if (scan.integer(8, "fingerprint") != pwmerge_lcm::routing_context_t::getHash()) return kUnknownEpisode;
  return scan.integer(8, "episode_id");
}

EpisodeContext context_from_message(const pwmerge_lcm::routing_context_t& m) {
  if (m.num_layers < 1) format_error("num_layers", "is " + std::to_string(m.num_layers) + "; a context needs at least one layer (one empty name: shared)");
  if (static_cast<std::size_t>(m.num_layers) != m.layer_names.size())
    format_error("num_layers", "is " + std::to_string(m.num_layers) + " but layer_names holds " + std::to_string(m.layer_names.size()));
  const bool shared = m.num_layers == 1 && m.layer_names.front().empty();
  std::set<std::string> seen;
  for (const auto& name : m.layer_names) {
    if (name.empty() && !shared) format_error("layer_names", "an empty (shared) name must be the only layer name, not one of " + std::to_string(m.num_layers));
    if (!seen.insert(name).second) format_error("layer_names", "layer " + name + " is given twice");
  }
  if (m.tokens <= 0) shape_error("tokens", "is " + std::to_string(m.tokens) + "; a context needs at least one token");
  if (m.width <= 0) shape_error("width", "is " + std::to_string(m.width) + "; must be > 0");
  if (m.num_values < 0 || static_cast<std::uint64_t>(m.num_values) != m.values.size())
    format_error("num_values", "is " + std::to_string(m.num_values) + " but values holds " + std::to_string(m.values.size()));
  const std::uint64_t per_layer = static_cast<std::uint64_t>(m.tokens) * static_cast<std::uint64_t>(m.width);  // < 2^62
  const auto layers = static_cast<std::uint64_t>(m.num_layers);
  if (per_layer > std::numeric_limits<std::uint64_t>::max() / layers || per_layer * layers != static_cast<std::uint64_t>(m.num_values))
    shape_error("num_values", "is " + std::to_string(m.num_values) + "; num_layers * tokens * width = " + std::to_string(m.num_layers) +
                                  " * " + std::to_string(m.tokens) + " * " + std::to_string(m.width));
  if (static_cast<std::size_t>(std::max<std::int32_t>(m.num_mask, 0)) != m.mask.size() || m.num_mask < 0)
    format_error("num_mask", "is " + std::to_string(m.num_mask) + " but mask holds " + std::to_string(m.mask.size()));
  if (m.num_mask != 0 && m.num_mask != m.tokens)
    shape_error("mask", "has " + std::to_string(m.num_mask) + " entries for " + std::to_string(m.tokens) + " tokens (give 0 or one per token)");

  EpisodeContext context;
  context.tokens = static_cast<std::uint64_t>(m.tokens);
  context.layers.reserve(layers);
  for (std::uint64_t l = 0; l < layers; ++l) {
    LayerContext layer;
    layer.layer = m.layer_names[l];
    layer.width = static_cast<std::uint64_t>(m.width);
    const auto first = m.values.begin() + static_cast<std::ptrdiff_t>(l * per_layer);
    layer.values.assign(first, first + static_cast<std::ptrdiff_t>(per_layer));
    context.layers.push_back(std::move(layer));
  }
  context.mask.reserve(m.mask.size());
  for (const std::int8_t valid : m.mask) context.mask.push_back(valid != 0 ? 1 : 0);
  return context;
}

pwmerge_lcm::routing_context_t context_message(std::int64_t episode_id, const EpisodeContext& context) {
  if (context.layers.empty()) throw_error(ErrorCategory::kShape, "", "the context has no layers");
  pwmerge_lcm::routing_context_t m;
  m.episode_id = episode_id;
  const std::uint64_t width = context.layers.front().width;
  constexpr auto kMax = static_cast<std::uint64_t>(std::numeric_limits<std::int32_t>::max());
  if (context.tokens > kMax || width > kMax || context.layers.size() > kMax)
    throw_error(ErrorCategory::kShape, "", "the context's counts exceed what an LCM message can carry");
  for (const auto& layer : context.layers) {
    if (layer.width != width)
      throw_error(ErrorCategory::kShape, "", "context layer " + layer.layer + " has width " + std::to_string(layer.width) +
                                                 ", another " + std::to_string(width) + "; one message carries one width");
    if (layer.values.size() != context.tokens * width)
      throw_error(ErrorCategory::kShape, "", "context layer " + layer.layer + " holds " + std::to_string(layer.values.size()) +
                                                 " values for " + std::to_string(context.tokens) + " tokens");
    m.layer_names.push_back(layer.layer);
    m.values.insert(m.values.end(), layer.values.begin(), layer.values.end());
  }
  m.num_layers = static_cast<std::int32_t>(context.layers.size());
  m.tokens = static_cast<std::int32_t>(context.tokens);
  m.width = static_cast<std::int32_t>(width);
  m.num_values = static_cast<std::int64_t>(m.values.size());
  for (const std::uint8_t valid : context.mask) m.mask.push_back(valid != 0 ? 1 : 0);
  m.num_mask = static_cast<std::int32_t>(m.mask.size());
  return m;
}

pwmerge_lcm::routing_decision_t decision_message(std::int64_t episode_id, const RoutingDecision& decision,
                                                 const std::vector<std::string>& names) {
  PWM_ASSERT(decision.scores.size() == names.size() && decision.weights.size() == decision.selected.size());
  pwmerge_lcm::routing_decision_t m = error_decision(episode_id, "", names);
  for (const std::size_t t : decision.selected) m.selected.push_back(names.at(t));
  m.weights = decision.weights;
  m.k = static_cast<std::int32_t>(m.selected.size());
  m.scores = decision.scores;
  m.num_scores = static_cast<std::int32_t>(m.scores.size());
  return m;
}

pwmerge_lcm::routing_decision_t error_decision(std::int64_t episode_id, const std::string& error,
                                               const std::vector<std::string>& names) {
  pwmerge_lcm::routing_decision_t m;
  m.episode_id = episode_id;
  m.error = error;
  m.expert_names = names;
  m.num_experts = static_cast<std::int32_t>(names.size());
  m.k = 0;
  m.num_scores = 0;
  return m;
}

}  // namespace pwmerge
