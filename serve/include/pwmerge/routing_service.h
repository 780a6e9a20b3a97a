// pwmerge/routing_service.h — the LCM routing service behind `pwmerge serve`.
//
// Subscribes to a context channel (pwmerge_lcm::routing_context_t), routes each context with
// a Router built once for the bank, and publishes one pwmerge_lcm::routing_decision_t per
// context on the decision channel, in arrival order. URL rules are in pwmerge/lcm_url.h.
//
// Contract
//  * answer() never throws: a message that does not decode, does not fit (see
//    routing_messages.h), names a layer the router does not score, or that the router refuses
//    (missing layer, width mismatch, non-finite value, no valid nonzero token) is answered
//    with `error` set to the reason and the context's episode id (kUnknownEpisode when the
//    bytes did not decode). The service then goes on with the next message.
//  * A decision for a valid context equals Router::route on context_from_message(message):
//    the same selected experts, weights, k and scores, bit for bit.
//  * The LCM handler installed by attach() catches everything; a failed publish is counted,
//    not thrown. Handling happens on the thread that calls LCM::handle / handleTimeout.
#pragma once

#include <pwmerge/routing_messages.h>

#include <lcm/lcm-cpp.hpp>

#include <cstdint>
#include <string>
#include <vector>

namespace pwmerge {

struct ServiceChannels {
  std::string context = "PWMERGE_CONTEXT";
  std::string decision = "PWMERGE_DECISION";
  // Both non-empty and distinct (a service answering on its own input channel would read its
  // decisions as contexts).
  bool is_valid(std::string* error) const;
};

class RoutingService {
 public:
  // `router` must outlive the service; `expert_names` (input order) must match its experts.
  // `threads` (0 = all cores) share each decision's products; the decisions do not depend on it.
  RoutingService(const Router& router, std::vector<std::string> expert_names, unsigned threads = 1);

  pwmerge_lcm::routing_decision_t answer(const pwmerge_lcm::routing_context_t& message) const;
  pwmerge_lcm::routing_decision_t answer(const void* data, std::size_t size) const;

  // Subscribes on `in` to channels.context and publishes decisions on `out` (may be `in`).
  // Both must outlive the service's use of them. Throws kUsage for invalid channels, kIo
  // when LCM refuses the subscription.
  void attach(lcm::LCM& in, lcm::LCM& out, const ServiceChannels& channels);

  std::uint64_t answered() const { return answered_; }        // contexts received and answered
  std::uint64_t failed() const { return failed_; }            // of which answered with an error
  std::uint64_t publish_failures() const { return publish_failures_; }
  const std::vector<std::string>& expert_names() const { return names_; }

 private:
  void on_message(const lcm::ReceiveBuffer* buffer, const std::string& channel);
  const Router* router_;
  std::vector<std::string> names_;
  std::vector<std::string> layers_;  // the router's scoring layers, for the unknown-layer check
  unsigned threads_ = 1;
  lcm::LCM* out_ = nullptr;
  std::string decision_channel_;
  std::uint64_t answered_ = 0, failed_ = 0, publish_failures_ = 0;
};

}  // namespace pwmerge
