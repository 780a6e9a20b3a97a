// The service: every bad context is answered with an error and its id; memq round trip.
#include "serve/serve_fixture.h"

#include <pwmerge/routing_service.h>

#include <gtest/gtest.h>

#include <cmath>
#include <limits>

namespace pwmerge::test {
namespace {

// A context for the tiny bank, built directly (not through the conversion under test).
EpisodeContext shared_context(std::uint64_t tokens, std::uint64_t seed) {
  EpisodeContext c;
  c.tokens = tokens;
  c.layers = {{"", kTinyWidth, context_values(tokens, kTinyWidth, seed)}};
  return c;
}

void expect_same_decision(const pwmerge_lcm::routing_decision_t& got, const RoutingDecision& want, const std::vector<std::string>& names) {
  EXPECT_TRUE(got.error.empty()) << got.error;
  EXPECT_EQ(got.k, static_cast<std::int32_t>(want.k));
  ASSERT_EQ(got.selected.size(), want.selected.size());
  for (std::size_t i = 0; i < want.selected.size(); ++i) EXPECT_EQ(got.selected[i], names[want.selected[i]]);
  EXPECT_EQ(got.weights, want.weights);  // bit for bit: the same computation
  EXPECT_EQ(got.scores, want.scores);
  EXPECT_EQ(got.expert_names, names);
}

TEST(RoutingService, AnswersLikeTheRouter) {
  const TinyRoutingBank tiny;
  const RoutingService service(*tiny.router, tiny.names);
  for (std::uint64_t seed = 1; seed <= 4; ++seed) {
    const EpisodeContext c = shared_context(5, seed);
    const auto decision = service.answer(context_message(static_cast<std::int64_t>(seed) * 10, c));
    EXPECT_EQ(decision.episode_id, static_cast<std::int64_t>(seed) * 10);
    expect_same_decision(decision, tiny.router->route(c), tiny.names);
  }
  // Per-layer contexts with padding: the same as the router on the same episode.
  EpisodeContext c;
  c.tokens = 4;
  c.layers = {{"blk.0.to_k", kTinyWidth, context_values(4, kTinyWidth, 8)}, {"blk.2.to_k", kTinyWidth, context_values(4, kTinyWidth, 9)}};
  c.mask = {1, 0, 1, 1};
  expect_same_decision(service.answer(context_message(77, c)), tiny.router->route(c), tiny.names);
  // Layers are found by name, whatever their order in the message.
  std::swap(c.layers[0], c.layers[1]);
  expect_same_decision(service.answer(context_message(78, c)), tiny.router->route(c), tiny.names);
}

TEST(RoutingService, RefusesANameCountThatDoesNotMatchTheRouter) {
  const TinyRoutingBank tiny;
  EXPECT_TRUE(catch_error([&] { RoutingService(*tiny.router, {"a", "b"}); }).thrown);
}

// Everything the router or the checks refuse comes back as an error with the episode id.
TEST(RoutingService, EveryBadContextGetsAnErrorNamingIt) {
  const TinyRoutingBank tiny;
  const RoutingService service(*tiny.router, tiny.names);
  const auto base = [] { return context_message(0, shared_context(3, 5)); };
  struct Case {
    const char* what;
    pwmerge_lcm::routing_context_t message;
    const char* expected;
  };
  std::vector<Case> cases;
  {
    auto m = base();
    m.width = 5;
    m.num_values = 15;
    m.values.resize(15);
    m.values[0] = 1;
    cases.push_back({"wrong width", m, "has width 5"});
  }
  {
    auto m = context_message(0, shared_context(3, 5));
    m.layer_names = {"blk.0.to_k", "blk.4.to_k"};
    m.num_layers = 2;
    m.values.insert(m.values.end(), m.values.begin(), m.values.end());
    m.num_values = static_cast<std::int64_t>(m.values.size());
    cases.push_back({"unknown layer", m, "blk.4.to_k"});
  }
  {
    auto m = base();
    m.layer_names = {"blk.2.to_k"};
    cases.push_back({"missing layer", m, "no context for scoring layer blk.0.to_k"});
  }
  {
    auto m = base();
    m.values[4] = std::numeric_limits<float>::quiet_NaN();
    cases.push_back({"NaN", m, "non-finite"});
  }
  {
    auto m = base();
    m.values[7] = std::numeric_limits<float>::infinity();
    cases.push_back({"Inf", m, "non-finite"});
  }
  {
    auto m = base();
    std::fill(m.values.begin(), m.values.end(), 0.0f);
    cases.push_back({"zero context", m, "no valid nonzero token"});
  }
  {
    auto m = base();
    m.mask = {0, 0, 0};
    m.num_mask = 3;
    cases.push_back({"all padding", m, "no valid nonzero token"});
  }
  {
    auto m = base();
    m.tokens = 0;
    cases.push_back({"no tokens", m, "tokens"});
  }
  {
    auto m = base();
    m.num_values = 3;
    cases.push_back({"values count", m, "num_values"});
  }
  std::int64_t id = 1000;
  for (Case& c : cases) {
    c.message.episode_id = ++id;
    const auto decision = service.answer(c.message);
    EXPECT_EQ(decision.episode_id, id) << c.what;
    EXPECT_NE(decision.error.find(c.expected), std::string::npos) << c.what << ": " << decision.error;
    EXPECT_EQ(decision.k, 0) << c.what;
    EXPECT_TRUE(decision.selected.empty() && decision.scores.empty()) << c.what;
    EXPECT_EQ(decision.num_experts, 3) << c.what;
  }
  // And the service is unharmed: the next good context is routed.
  const EpisodeContext good = shared_context(3, 6);
  expect_same_decision(service.answer(context_message(1, good)), tiny.router->route(good), tiny.names);
}

TEST(RoutingService, UndecodableBytesGetAnError) {
  const TinyRoutingBank tiny;
  const RoutingService service(*tiny.router, tiny.names);
  const std::vector<std::uint8_t> junk = {1, 2, 3, 4, 5};
  const auto decision = service.answer(junk.data(), junk.size());
  EXPECT_EQ(decision.episode_id, kUnknownEpisode);
  EXPECT_NE(decision.error.find("fingerprint"), std::string::npos) << decision.error;

  const auto m = context_message(31, shared_context(3, 5));
  std::vector<std::uint8_t> bytes(static_cast<std::size_t>(m.getEncodedSize()));
  m.encode(bytes.data(), 0, static_cast<int>(bytes.size()));
  const auto truncated = service.answer(bytes.data(), bytes.size() - 9);
  EXPECT_EQ(truncated.episode_id, 31);
  EXPECT_FALSE(truncated.error.empty());
  expect_same_decision(service.answer(bytes.data(), bytes.size()), tiny.router->route(shared_context(3, 5)), tiny.names);
}

TEST(RoutingService, ChannelsMustBeNamedAndDistinct) {
  std::string error;
  EXPECT_TRUE(ServiceChannels{}.is_valid(&error));
  EXPECT_FALSE((ServiceChannels{"", "D"}.is_valid(&error)));
  EXPECT_FALSE((ServiceChannels{"C", "C"}.is_valid(&error)));
  EXPECT_NE(error.find("own decisions"), std::string::npos);
}

struct DecisionSink {
  std::vector<pwmerge_lcm::routing_decision_t> received;
  void on(const lcm::ReceiveBuffer*, const std::string&, const pwmerge_lcm::routing_decision_t* m) { received.push_back(*m); }
};

TEST(RoutingService, MemqRoundTrip) {
  const TinyRoutingBank tiny(Selection{false, 2});
  RoutingService service(*tiny.router, tiny.names);
  lcm::LCM lcm("memq://");
  ASSERT_TRUE(lcm.good());
  // A channel with regex characters is meant literally.
  const ServiceChannels channels{"ctx.in+1", "decisions"};
  service.attach(lcm, lcm, channels);
  DecisionSink sink;
  lcm.subscribe(channels.decision, &DecisionSink::on, &sink);

  std::vector<EpisodeContext> contexts = {shared_context(4, 21), shared_context(7, 22)};
  for (std::size_t i = 0; i < contexts.size(); ++i) {
    const auto m = context_message(static_cast<std::int64_t>(i), contexts[i]);
    ASSERT_EQ(lcm.publish(channels.context, &m), 0);
  }
  const std::vector<std::uint8_t> junk = {9, 9, 9};
  ASSERT_EQ(lcm.publish(channels.context, junk.data(), static_cast<unsigned>(junk.size())), 0);
  const auto ignored = context_message(5, contexts[0]);
  ASSERT_EQ(lcm.publish("ctxXin+1", &ignored), 0);  // '.' must not match any character
  ASSERT_EQ(lcm.publish("ctx.in1", &ignored), 0);   // nor '+' mean "one or more"

  for (int i = 0; i < 50 && sink.received.size() < 3; ++i) lcm.handleTimeout(20);
  while (lcm.handleTimeout(20) > 0) {
  }  // anything further would be a bug
  ASSERT_EQ(sink.received.size(), 3u);
  EXPECT_EQ(service.answered(), 3u);
  EXPECT_EQ(service.failed(), 1u);
  EXPECT_EQ(service.publish_failures(), 0u);
  for (std::size_t i = 0; i < contexts.size(); ++i) {
    EXPECT_EQ(sink.received[i].episode_id, static_cast<std::int64_t>(i));
    const RoutingDecision want = tiny.router->route(contexts[i]);
    EXPECT_EQ(want.k, 2u);
    expect_same_decision(sink.received[i], want, tiny.names);
  }
  EXPECT_EQ(sink.received[2].episode_id, kUnknownEpisode);
  EXPECT_FALSE(sink.received[2].error.empty());
}

}  // namespace
}  // namespace pwmerge::test
