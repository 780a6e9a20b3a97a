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

// The interface rule for real fine-tunes (Isaac-GR00T gr00t/experiment/runner.py writes only
// the fine-tuning dataset's tag into each run's experiment_cfg/metadata.json; the base's file
// lists the pre-training embodiments): experts are compared with each other, never the base.
class InterfaceChecks : public ::testing::Test {
 protected:
  std::string expert(const std::string& name, const std::string& module, const std::string& metadata) {
    ExpertSpec spec{name, lora_config(2, 2, {module}), {{module, {random_matrix(2, 4, 1), random_matrix(4, 2, 2)}}}, metadata};
    return write_expert(dir_ / "experts", spec);
  }
  struct Opened {
    std::vector<PeftAdapter> adapters;
    std::vector<const PeftAdapter*> ptrs;
  };
  static Opened open_all(const std::vector<std::string>& folders) {
    Opened o;
    for (const auto& f : folders) o.adapters.push_back(PeftAdapter::open(f));
    for (const auto& a : o.adapters) o.ptrs.push_back(&a);
    return o;
  }
  void expect_interface_error(const std::vector<std::string>& folders, const std::vector<std::string>& needles) {
    const Opened o = open_all(folders);
    try {
      check_experts(builtin_gr00t_n15_profile(), nullptr, o.ptrs);
      FAIL() << "accepted";
    } catch (const Error& e) {
      EXPECT_EQ(e.category(), ErrorCategory::kInterface);
      for (const auto& n : needles) EXPECT_NE(std::string(e.what()).find(n), std::string::npos) << e.what();
    }
  }
  // A base metadata file describing a pre-training embodiment only, as the real base's does.
  static std::string pretraining_metadata() {
    Json doc = Json::parse(tiny_metadata(3.0));
    Json entry = doc["new_embodiment"];
    entry["embodiment_tag"] = "gr1";
    return Json{{"gr1", entry}}.dump(4);
  }
  TempDir dir_;
};

TEST_F(InterfaceChecks, LoraOnAFrozenTensorIsRefused) {
  expect_interface_error({expert("rogue", "action_head.action_decoder.layer1", tiny_metadata())}, {"rogue", "action_head.action_decoder.layer1.weight"});
}

TEST_F(InterfaceChecks, SharedExpertMetadataIsAcceptedWhateverTheBaseHolds) {
  const std::string base = write_base(dir_ / "base", BaseSpec{{{"x.weight", random_matrix(4, 4, 1)}}, Dtype::kF32, false, pretraining_metadata()});
  const Opened o = open_all({expert("a", "m.q", tiny_metadata()), expert("b", "m.q", tiny_metadata())});
  EXPECT_NO_THROW(check_experts(builtin_gr00t_n15_profile(), nullptr, o.ptrs));
  const auto choices = choose_frozen_files(builtin_gr00t_n15_profile(), &base, o.ptrs);
  ASSERT_EQ(choices.size(), 1u);
  EXPECT_EQ(choices[0].file, "experiment_cfg/metadata.json");
  EXPECT_EQ(choices[0].source, FrozenFileSource::kExperts);
  EXPECT_EQ(choices[0].path, o.adapters[0].folder() + "/experiment_cfg/metadata.json");  // the first expert's bytes
}

TEST_F(InterfaceChecks, EqualValuesWithOtherBytesAreShared) {
  // Re-indented, keys reordered, 1.0 written as 1: the same normalization.
  Json doc = Json::parse(tiny_metadata());
  Json reordered = Json::object();
  reordered["new_embodiment"]["embodiment_tag"] = "new_embodiment";
  reordered["new_embodiment"]["modalities"] = doc["new_embodiment"]["modalities"];
  reordered["new_embodiment"]["statistics"] = doc["new_embodiment"]["statistics"];
  reordered["new_embodiment"]["statistics"]["state"]["arm"]["max"][0] = 1;  // an integer 1 for 1.0
  const std::string other = reordered.dump(2);
  ASSERT_NE(other, tiny_metadata());
  const Opened o = open_all({expert("a", "m.q", tiny_metadata()), expert("b", "m.q", other)});
  EXPECT_NO_THROW(check_experts(builtin_gr00t_n15_profile(), nullptr, o.ptrs));
  const auto agreement = compare_frozen_files(builtin_gr00t_n15_profile(), o.ptrs);
  ASSERT_EQ(agreement.size(), 1u);
  EXPECT_TRUE(agreement[0].shared());
  EXPECT_EQ(agreement[0].carriers, (std::vector<std::size_t>{0, 1}));
}

TEST_F(InterfaceChecks, DifferentStatisticsAreRefusedNamingBothExpertsAndTheStatistic) {
  expect_interface_error({expert("ok", "m.q", tiny_metadata()), expert("also-ok", "m.q", tiny_metadata()), expert("drifted", "m.q", tiny_metadata(1.5))},
                         {"'drifted'", "'ok'", "new_embodiment.statistics.state.arm.q99[0]"});
  const Opened o = open_all({dir_ / "experts/ok", dir_ / "experts/drifted"});
  const auto agreement = compare_frozen_files(builtin_gr00t_n15_profile(), o.ptrs);
  ASSERT_TRUE(agreement[0].differing.has_value());
  EXPECT_EQ(*agreement[0].differing, 1u);
}

TEST_F(InterfaceChecks, AnExpertWithoutTheFileIsRefusedWhenOthersCarryIt) {
  expect_interface_error({expert("with", "m.q", tiny_metadata()), expert("nometa", "m.q", "")}, {"'nometa'", "experiment_cfg/metadata.json", "'with'"});
}

TEST_F(InterfaceChecks, WithoutExpertFilesTheBasesIsKept) {
  const std::string base = write_base(dir_ / "base", BaseSpec{{{"x.weight", random_matrix(4, 4, 1)}}, Dtype::kF32, false, pretraining_metadata()});
  const Opened o = open_all({expert("p", "m.q", ""), expert("q", "m.q", "")});
  EXPECT_NO_THROW(check_experts(builtin_gr00t_n15_profile(), nullptr, o.ptrs));
  const auto choices = choose_frozen_files(builtin_gr00t_n15_profile(), &base, o.ptrs);
  ASSERT_EQ(choices.size(), 1u);
  EXPECT_EQ(choices[0].source, FrozenFileSource::kBase);
  EXPECT_EQ(choices[0].path, base + "/experiment_cfg/metadata.json");
  EXPECT_TRUE(choose_frozen_files(builtin_gr00t_n15_profile(), nullptr, o.ptrs).empty());  // no base: nothing to carry
}

TEST_F(InterfaceChecks, AutoProfileSeesExpertMetadataToo) {
  const std::string base = write_base(dir_ / "base", BaseSpec{{{"x.weight", random_matrix(4, 4, 1)}}, Dtype::kF32, false, ""});
  const Opened with = open_all({expert("a", "m.q", tiny_metadata())});
  EXPECT_EQ(resolve_profile("auto", &base, with.ptrs).name, "gr00t-n1.5");
  const Opened without = open_all({expert("b", "m.q", "")});
  EXPECT_EQ(resolve_profile("auto", &base, without.ptrs).name, "none");
}

}  // namespace
}  // namespace pwmerge::test
