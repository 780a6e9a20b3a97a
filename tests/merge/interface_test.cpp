// Frozen action interface: globs, profiles, and the checks on experts.
#include "merge/bank_fixture.h"

#include <pwmerge/error.h>
#include <pwmerge/interface.h>

#include <gtest/gtest.h>

namespace pwmerge::test {
namespace {

TEST(Interface, GlobMatching) {
  EXPECT_TRUE(glob_match("action_head.action_encoder.*", "action_head.action_encoder.W1.W"));
  EXPECT_FALSE(glob_match("action_head.action_encoder.*", "action_head.action_encoderX"));
  EXPECT_FALSE(glob_match("action_head.action_encoder.*", "x.action_head.action_encoder.W1"));
  EXPECT_TRUE(glob_match("*.to_k.*", "a.b.to_k.weight"));
  EXPECT_TRUE(glob_match("a?c", "abc"));
  EXPECT_FALSE(glob_match("a?c", "ac"));
  EXPECT_TRUE(glob_match("*", ""));
  EXPECT_TRUE(glob_match("a*b*c", "a__b__b__c"));
}

TEST(Interface, BuiltinGr00tProfileFreezesTheActionInterface) {
  const InterfaceProfile p = builtin_gr00t_n15_profile();
  EXPECT_TRUE(p.is_frozen_tensor("action_head.state_encoder.layer1.W"));
  EXPECT_TRUE(p.is_frozen_tensor("action_head.action_decoder.layer2.b"));
  EXPECT_TRUE(p.is_frozen_tensor("action_head.action_encoder.W3.W"));
  EXPECT_FALSE(p.is_frozen_tensor("action_head.model.transformer_blocks.0.attn1.to_k.weight"));
  EXPECT_EQ(p.frozen_files, (std::vector<std::string>{"experiment_cfg/metadata.json"}));
}

TEST(Interface, UserProfilesAreValidated) {
  const InterfaceProfile p = parse_profile(Json::parse(R"({"name":"pi0","frozen_tensors":["proj.*"],"frozen_files":["norm.json"]})"), "p.json");
  EXPECT_TRUE(p.is_frozen_tensor("proj.weight"));
  EXPECT_THROW(parse_profile(Json::parse(R"({"frozen_tensors":["a"]})"), "p.json"), Error);          // no name
  EXPECT_THROW(parse_profile(Json::parse(R"({"name":"x"})"), "p.json"), Error);                     // freezes nothing
  EXPECT_THROW(parse_profile(Json::parse(R"({"name":"x","frozen_files":["../x"]})"), "p.json"), Error);
  EXPECT_THROW(parse_profile(Json::parse(R"({"name":"x","frozen_tensors":"a"})"), "p.json"), Error);
}

class InterfaceChecks : public ::testing::Test {
 protected:
  std::string expert(const std::string& name, const std::string& module, const std::string& metadata) {
    ExpertSpec spec{name, lora_config(2, 2, {module}), {{module, {random_matrix(2, 4, 1), random_matrix(4, 2, 2)}}}, metadata};
    return write_expert(dir_ / "experts", spec);
  }
  void expect_interface_error(const std::vector<std::string>& folders, const std::string& base, const std::vector<std::string>& needles) {
    std::vector<PeftAdapter> adapters;
    for (const auto& f : folders) adapters.push_back(PeftAdapter::open(f));
    std::vector<const PeftAdapter*> ptrs;
    for (const auto& a : adapters) ptrs.push_back(&a);
    try {
      check_experts(builtin_gr00t_n15_profile(), base.empty() ? nullptr : &base, nullptr, ptrs);
      FAIL() << "accepted";
    } catch (const Error& e) {
      EXPECT_EQ(e.category(), ErrorCategory::kInterface);
      for (const auto& n : needles) EXPECT_NE(std::string(e.what()).find(n), std::string::npos) << e.what();
    }
  }
  TempDir dir_;
};

TEST_F(InterfaceChecks, LoraOnAFrozenTensorIsRefused) {
  const std::string base = write_base(dir_ / "base", BaseSpec{{{"x.weight", random_matrix(4, 4, 1)}}, Dtype::kF32, false, tiny_metadata()});
  expect_interface_error({expert("rogue", "action_head.action_decoder.layer1", tiny_metadata())}, base,
                         {"rogue", "action_head.action_decoder.layer1.weight"});
}

TEST_F(InterfaceChecks, DifferentStatisticsAreRefusedNamingTheStatistic) {
  const std::string base = write_base(dir_ / "base", BaseSpec{{{"x.weight", random_matrix(4, 4, 1)}}, Dtype::kF32, false, tiny_metadata()});
  expect_interface_error({expert("ok", "m.q", tiny_metadata()), expert("drifted", "m.q", tiny_metadata(1.5))}, base,
                         {"drifted", "new_embodiment.statistics", "q99"});
  expect_interface_error({expert("nometa", "m.q", "")}, base, {"nometa", "experiment_cfg/metadata.json"});
}

TEST_F(InterfaceChecks, WithoutABaseExpertsAreComparedWithEachOther) {
  expect_interface_error({expert("first", "m.q", tiny_metadata()), expert("second", "m.q", tiny_metadata(2.0))}, "", {"second", "first expert"});
}

}  // namespace
}  // namespace pwmerge::test
