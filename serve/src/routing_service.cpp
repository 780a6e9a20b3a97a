#include <pwmerge/routing_service.h>

#include <pwmerge/error.h>

#include <algorithm>
#include <cctype>

namespace pwmerge {
namespace {

// LCM subscribes by regular expression; a channel is meant literally.
std::string literal_channel_pattern(const std::string& channel) {
  std::string pattern;
  for (const char c : channel) {
    if (std::isalnum(static_cast<unsigned char>(c)) == 0 && c != '_') pattern += '\\';
    pattern += c;
  }
  return pattern;
}

}  // namespace

bool ServiceChannels::is_valid(std::string* error) const {
  auto fail = [&](const std::string& text) {
    if (error) *error = text;
    return false;
  };
  if (context.empty() || decision.empty()) return fail("the context and decision channels must be named");
  if (context == decision) return fail("the context and decision channels are both " + context + "; the service would read its own decisions");
  return true;
}

RoutingService::RoutingService(const Router& router, std::vector<std::string> expert_names, unsigned threads)
    : router_(&router), names_(std::move(expert_names)), layers_(router.layer_names()), threads_(threads) {
  if (names_.size() != router.experts())
    throw_error(ErrorCategory::kUsage, "", std::to_string(names_.size()) + " expert names for a router over " + std::to_string(router.experts()) + " experts");
}

pwmerge_lcm::routing_decision_t RoutingService::answer(const pwmerge_lcm::routing_context_t& message) const {
  try {
    const EpisodeContext context = context_from_message(message);
    if (!context.shared())
      for (const auto& layer : context.layers)
        if (std::find(layers_.begin(), layers_.end(), layer.layer) == layers_.end())
          throw_error(ErrorCategory::kUsage, "",
                      "context layer " + layer.layer + " is not a scoring layer of this service (it scores " +
                          std::to_string(layers_.size()) + " layers, e.g. " + layers_.front() + ")");
    return decision_message(message.episode_id, router_->route(context, threads_), names_);
  } catch (const std::exception& e) {
    // pwmerge::Error for anything wrong with the message; bad_alloc and the like are
    // answered the same way so that one message cannot stop the service.
    return error_decision(message.episode_id, e.what(), names_);
  }
}

pwmerge_lcm::routing_decision_t RoutingService::answer(const void* data, std::size_t size) const {
  pwmerge_lcm::routing_context_t message;
  try {
    message = decode_context(data, size);
  } catch (const std::exception& e) {
    return error_decision(peek_episode_id(data, size), e.what(), names_);
  }
  return answer(message);
}

void RoutingService::attach(lcm::LCM& in, lcm::LCM& out, const ServiceChannels& channels) {
  std::string error;
  if (!channels.is_valid(&error)) throw_error(ErrorCategory::kUsage, "", error);
  out_ = &out;
  decision_channel_ = channels.decision;
  if (in.subscribe(literal_channel_pattern(channels.context), &RoutingService::on_message, this) == nullptr)
    throw_error(ErrorCategory::kIo, "", "LCM refused the subscription to channel " + channels.context);
}

void RoutingService::on_message(const lcm::ReceiveBuffer* buffer, const std::string& /*channel*/) {
  try {
    const pwmerge_lcm::routing_decision_t decision = answer(buffer->data, buffer->data_size);
    ++answered_;
    if (!decision.error.empty()) ++failed_;
    if (out_->publish(decision_channel_, &decision) != 0) ++publish_failures_;
  } catch (...) {
    // Nothing may escape into LCM's C dispatch loop.
    ++publish_failures_;
  }
}

}  // namespace pwmerge
