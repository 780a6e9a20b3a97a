// Context messages -> EpisodeContext and decisions -> messages, without any LCM I/O.
#include "serve/serve_fixture.h"

#include <pwmerge/routing_messages.h>
#include <pwmerge/routing_service.h>

#include <gtest/gtest.h>

#include <cstring>
#include <functional>

namespace pwmerge::test {
namespace {

pwmerge_lcm::routing_context_t message(std::int64_t id, std::vector<std::string> names, std::int32_t tokens, std::int32_t width,
                                       std::vector<float> values, std::vector<std::int8_t> mask = {}) {
  pwmerge_lcm::routing_context_t m;
  m.episode_id = id;
  m.num_layers = static_cast<std::int32_t>(names.size());
  m.layer_names = std::move(names);
  m.tokens = tokens;
  m.width = width;
  m.num_values = static_cast<std::int64_t>(values.size());
  m.values = std::move(values);
  m.num_mask = static_cast<std::int32_t>(mask.size());
  m.mask = std::move(mask);
  return m;
}

std::vector<std::uint8_t> encode(const pwmerge_lcm::routing_context_t& m) {
  std::vector<std::uint8_t> bytes(static_cast<std::size_t>(m.getEncodedSize()));
  EXPECT_EQ(m.encode(bytes.data(), 0, static_cast<int>(bytes.size())), static_cast<int>(bytes.size()));
  return bytes;
}

void put_be(std::vector<std::uint8_t>& bytes, std::size_t offset, std::uint64_t value, std::size_t width) {
  for (std::size_t i = 0; i < width; ++i) bytes[offset + i] = static_cast<std::uint8_t>(value >> (8 * (width - 1 - i)));
}

TEST(RoutingMessages, SharedContextWithMask) {
  const auto m = message(7, {""}, 3, 2, {1, 2, 3, 4, 5, 6}, {1, 0, 5});
  const EpisodeContext c = context_from_message(m);
  EXPECT_TRUE(c.shared());
  EXPECT_EQ(c.tokens, 3u);
  ASSERT_EQ(c.layers.size(), 1u);
  EXPECT_EQ(c.layers[0].width, 2u);
  EXPECT_EQ(c.layers[0].values, (std::vector<float>{1, 2, 3, 4, 5, 6}));
  EXPECT_EQ(c.mask, (std::vector<std::uint8_t>{1, 0, 1}));  // nonzero = valid, normalised to 1
  // A shared context serves every layer name.
  EXPECT_EQ(c.find("blk.0.to_k"), &c.layers[0]);
}

TEST(RoutingMessages, PerLayerContextsAreSlicedInLayerOrder) {
  const auto m = message(8, {"b.layer", "a.layer"}, 2, 3, {0, 1, 2, 3, 4, 5, 10, 11, 12, 13, 14, 15});
  const EpisodeContext c = context_from_message(m);
  EXPECT_FALSE(c.shared());
  EXPECT_TRUE(c.mask.empty());
  ASSERT_NE(c.find("a.layer"), nullptr);
  ASSERT_NE(c.find("b.layer"), nullptr);
  EXPECT_EQ(c.find("b.layer")->values, (std::vector<float>{0, 1, 2, 3, 4, 5}));
  EXPECT_EQ(c.find("a.layer")->values, (std::vector<float>{10, 11, 12, 13, 14, 15}));
  EXPECT_EQ(c.find("c.layer"), nullptr);
}

TEST(RoutingMessages, ContextMessageInvertsConversionAndSurvivesTheWire) {
  const auto m = message(-3, {"x", "y"}, 2, 2, {1, 2, 3, 4, 5, 6, 7, 8}, {0, 1});
  const auto back = context_message(m.episode_id, context_from_message(m));
  EXPECT_EQ(back.episode_id, -3);
  EXPECT_EQ(back.layer_names, m.layer_names);
  EXPECT_EQ(back.num_layers, 2);
  EXPECT_EQ(back.tokens, 2);
  EXPECT_EQ(back.width, 2);
  EXPECT_EQ(back.values, m.values);
  EXPECT_EQ(back.num_values, 8);
  EXPECT_EQ(back.mask, m.mask);
  EXPECT_EQ(back.num_mask, 2);
  const auto bytes = encode(back);
  const auto decoded = decode_context(bytes.data(), bytes.size());
  EXPECT_EQ(decoded.values, m.values);
  EXPECT_EQ(decoded.layer_names, m.layer_names);
  EXPECT_EQ(peek_episode_id(bytes.data(), bytes.size()), -3);
}

TEST(RoutingMessages, ContextMessageRefusesMixedWidths) {
  EpisodeContext c;
  c.tokens = 1;
  c.layers = {{"a", 2, {1, 2}}, {"b", 3, {1, 2, 3}}};
  const Caught caught = catch_error([&] { context_message(0, c); });
  EXPECT_TRUE(caught.thrown);
  EXPECT_NE(caught.what.find("one width"), std::string::npos) << caught.what;
}

// Each malformed message names its problem (a field and the numbers involved).
TEST(RoutingMessages, EveryInconsistentCountIsRefusedNamingTheField) {
  struct Case {
    const char* what;
    std::function<void(pwmerge_lcm::routing_context_t&)> mutate;
    const char* field;
    const char* expected;
  };
  const std::vector<Case> cases = {
      {"no layers", [](auto& m) { m.num_layers = 0; m.layer_names.clear(); m.num_values = 0; m.values.clear(); }, "num_layers", "at least one layer"},
      {"count vs names", [](auto& m) { m.num_layers = 3; }, "num_layers", "layer_names holds 2"},
      {"duplicate layer", [](auto& m) { m.layer_names[1] = m.layer_names[0]; }, "layer_names", "given twice"},
      {"empty name among layers", [](auto& m) { m.layer_names[1] = ""; }, "layer_names", "only layer name"},
      {"zero tokens", [](auto& m) { m.tokens = 0; }, "tokens", "at least one token"},
      {"negative tokens", [](auto& m) { m.tokens = -2; }, "tokens", "is -2"},
      {"zero width", [](auto& m) { m.width = 0; }, "width", "must be > 0"},
      {"num_values vs values", [](auto& m) { m.num_values = 11; }, "num_values", "values holds 12"},
      {"values vs shape", [](auto& m) { m.values.pop_back(); m.num_values = 11; }, "num_values", "2 * 2 * 3"},
      {"overflowing shape", [](auto& m) { m.tokens = 1 << 30; m.width = 1 << 30; }, "num_values", "1073741824"},
      {"mask vs tokens", [](auto& m) { m.mask = {1}; m.num_mask = 1; }, "mask", "1 entries for 2 tokens"},
      {"num_mask vs mask", [](auto& m) { m.num_mask = 2; m.mask = {1}; }, "num_mask", "mask holds 1"},
  };
  // The service answers each with that text and the message's own episode id.
  const TinyRoutingBank tiny;
  const RoutingService service(*tiny.router, tiny.names);
  std::int64_t id = 40;
  for (const Case& c : cases) {
    auto m = message(++id, {"blk.0.to_k", "blk.2.to_k"}, 2, 3, context_values(4, 3, 1));
    c.mutate(m);
    const Caught caught = catch_error([&] { context_from_message(m); });
    EXPECT_TRUE(caught.thrown) << c.what;
    EXPECT_NE(caught.what.find(std::string("routing_context_t.") + c.field + " "), std::string::npos) << c.what << ": " << caught.what;
    EXPECT_NE(caught.what.find(c.expected), std::string::npos) << c.what << ": " << caught.what;
    const auto decision = service.answer(m);
    EXPECT_EQ(decision.episode_id, id) << c.what;
    EXPECT_EQ(decision.error, caught.what) << c.what;
    EXPECT_EQ(decision.k, 0) << c.what;
  }
}

TEST(RoutingMessages, EveryTruncationOfTheBytesIsRefused) {
  const auto bytes = encode(message(99, {"blk.0.to_k"}, 2, 2, {1, 2, 3, 4}, {1, 1}));
  for (std::size_t size = 0; size < bytes.size(); ++size) {
    const Caught caught = catch_error([&] { decode_context(bytes.data(), size); });
    EXPECT_TRUE(caught.thrown) << size;
    // The id is recoverable once the fingerprint and the id itself are there.
    EXPECT_EQ(peek_episode_id(bytes.data(), size), size >= 16 ? 99 : kUnknownEpisode) << size;
  }
  EXPECT_NO_THROW(decode_context(bytes.data(), bytes.size()));
}

TEST(RoutingMessages, HostileCountsAreRefusedBeforeAllocation) {
  const auto good = encode(message(5, {"ab"}, 2, 2, {1, 2, 3, 4}));
  // Layout: fingerprint 8, episode_id 8, num_layers 4 @16, name (4 + 3) @20, tokens @27,
  // width @31, num_values 8 @35, values 16 @43, num_mask 4 @59.
  ASSERT_EQ(good.size(), 63u);
  struct Case {
    std::size_t offset, width;
    std::uint64_t value;
    const char* field;
  };
  for (const Case& c : {Case{16, 4, 0x7fffffff, "num_layers"}, Case{16, 4, 0xffffffff, "num_layers"}, Case{20, 4, 0, "layer_names"},
                        Case{20, 4, 0x7fffffff, "layer_names"}, Case{35, 8, 0x0000100000000000ull, "num_values"},
                        Case{35, 8, ~0ull, "num_values"}, Case{59, 4, 0x7fffffff, "num_mask"}}) {
    auto bytes = good;
    put_be(bytes, c.offset, c.value, c.width);
    const Caught caught = catch_error([&] { decode_context(bytes.data(), bytes.size()); });
    EXPECT_TRUE(caught.thrown) << c.field;
    EXPECT_NE(caught.what.find(std::string("routing_context_t.") + c.field + " "), std::string::npos) << caught.what;
    EXPECT_EQ(caught.category, ErrorCategory::kFormat);
  }
}

TEST(RoutingMessages, OtherTypesAreRefusedByFingerprint) {
  pwmerge_lcm::routing_decision_t decision = error_decision(3, "x", {"a"});
  std::vector<std::uint8_t> bytes(static_cast<std::size_t>(decision.getEncodedSize()));
  decision.encode(bytes.data(), 0, static_cast<int>(bytes.size()));
  const Caught caught = catch_error([&] { decode_context(bytes.data(), bytes.size()); });
  EXPECT_TRUE(caught.thrown);
  EXPECT_NE(caught.what.find("routing_context_t.fingerprint"), std::string::npos) << caught.what;
  EXPECT_EQ(peek_episode_id(bytes.data(), bytes.size()), kUnknownEpisode);
}

TEST(RoutingMessages, DecisionCarriesNamesWeightsKAndScores) {
  RoutingDecision d;
  d.scores = {0.5, 1.5, 1.0};
  d.ranking = {1, 2, 0};
  d.k = 2;
  d.selected = {1, 2};
  d.weights = {0.6, 0.4};
  const auto m = decision_message(12, d, {"a", "b", "c"});
  EXPECT_EQ(m.episode_id, 12);
  EXPECT_TRUE(m.error.empty());
  EXPECT_EQ(m.expert_names, (std::vector<std::string>{"a", "b", "c"}));
  EXPECT_EQ(m.num_experts, 3);
  EXPECT_EQ(m.k, 2);
  EXPECT_EQ(m.selected, (std::vector<std::string>{"b", "c"}));
  EXPECT_EQ(m.weights, (std::vector<double>{0.6, 0.4}));
  EXPECT_EQ(m.num_scores, 3);
  EXPECT_EQ(m.scores, d.scores);
  // Counts agree with the arrays, so it encodes and decodes to the same thing.
  std::vector<std::uint8_t> bytes(static_cast<std::size_t>(m.getEncodedSize()));
  ASSERT_EQ(m.encode(bytes.data(), 0, static_cast<int>(bytes.size())), static_cast<int>(bytes.size()));
  pwmerge_lcm::routing_decision_t back;
  ASSERT_EQ(back.decode(bytes.data(), 0, static_cast<int>(bytes.size())), static_cast<int>(bytes.size()));
  EXPECT_EQ(back.selected, m.selected);
  EXPECT_EQ(back.weights, m.weights);

  const auto e = error_decision(13, "broken", {"a", "b", "c"});
  EXPECT_EQ(e.episode_id, 13);
  EXPECT_EQ(e.error, "broken");
  EXPECT_EQ(e.k, 0);
  EXPECT_EQ(e.num_scores, 0);
  EXPECT_EQ(e.num_experts, 3);
}

}  // namespace
}  // namespace pwmerge::test
