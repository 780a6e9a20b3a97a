// pwmerge.json as one type: every field survives a round trip, and a manifest that lacks a
// field, has the wrong type or an unknown value is refused naming the field.
#include <pwmerge/error.h>
#include <pwmerge/manifest.h>

#include <gtest/gtest.h>

namespace pwmerge::test {
namespace {

Manifest full_manifest() {
  Manifest m;
  m.tool_version = "9.9.9";
  m.tool_commit = "abc1234";
  m.format = OutputFormat::kAdapter;
  m.dtype = OutputDtype::kF32;
  m.merge = {{"method", "ties"}, {"density", 0.2}, {"experts", {"a", "b"}}, {"lambda", 0.5}};
  m.interface.profile = builtin_gr00t_n15_profile();
  m.interface.checks_enforced = false;
  m.interface.verified = false;
  m.interface.frozen_tensors = {{"action_head.action_encoder.w", std::string(64, 'a')}};
  m.interface.frozen_files = {{"experiment_cfg/metadata.json", std::string(64, 'b'), FrozenFileSource::kExperts}};
  m.interface.problems = {"the experts do not share one experiment_cfg/metadata.json"};
  m.base_files = std::vector<FileRecord>{{"config.json", 12, std::string(64, 'c')}};
  m.experts = {{"a", {{"adapter_config.json", 3, std::string(64, 'd')}}}, {"b", {}}};
  m.outputs = {{"adapter_model.safetensors", 1000, std::string(64, 'e')}};
  ModuleReport module;
  module.module = "blk.q";
  module.rank = 4;
  module.dropped_energy_fraction = 0.25;
  module.diagnostics = {{"kept", 7}};
  m.modules = {module};
  m.out_rank = 4;
  return m;
}

InputJson as_input(const Json& j) { return InputJson(j); }

TEST(Manifest, EveryFieldSurvivesARoundTrip) {
  const Manifest m = full_manifest();
  const Json written = m.to_json();
  const Manifest back = Manifest::from_json(as_input(written), "pwmerge.json");
  EXPECT_EQ(as_input(back.to_json()), as_input(written));
  EXPECT_EQ(back.lambda(), 0.5);
  EXPECT_EQ(back.format, OutputFormat::kAdapter);
  EXPECT_FALSE(back.interface.checks_enforced);
  ASSERT_EQ(back.interface.frozen_files.size(), 1u);
  EXPECT_EQ(back.interface.frozen_files[0].source, FrozenFileSource::kExperts);
  ASSERT_TRUE(back.base_files.has_value());
  EXPECT_EQ((*back.base_files)[0], (FileRecord{"config.json", 12, std::string(64, 'c')}));
  EXPECT_EQ(back.modules[0].dropped_energy_fraction, 0.25);
  EXPECT_EQ(back.out_rank, std::optional<std::int64_t>(4));
}

TEST(Manifest, KeysComeInTheDocumentedOrder) {
  const Json j = full_manifest().to_json();
  std::vector<std::string> keys;
  for (const auto& [key, value] : j.items()) keys.push_back(key);
  EXPECT_EQ(keys, (std::vector<std::string>{"tool", "format", "dtype", "merge", "interface", "inputs", "outputs", "modules", "out_rank"}));
  Json merge_keys = Json::array();
  for (const auto& [key, value] : j["merge"].items()) merge_keys.push_back(key);
  EXPECT_EQ(merge_keys.back(), "lambda");
}

TEST(Manifest, EmptyProfileAndNoBaseOmitTheirEntries) {
  Manifest m = full_manifest();
  m.interface = InterfaceRecord{};
  m.interface.verified = true;
  m.base_files.reset();
  m.out_rank.reset();
  const Json j = m.to_json();
  EXPECT_FALSE(j["interface"].contains("frozen_tensors"));
  EXPECT_FALSE(j["interface"].contains("problems"));
  EXPECT_FALSE(j["inputs"].contains("base"));
  EXPECT_FALSE(j.contains("out_rank"));
  EXPECT_FALSE(j["modules"][0].contains("dropped_energy_fraction"));  // recorded only with out_rank
  const Manifest back = Manifest::from_json(as_input(j), "pwmerge.json");
  EXPECT_TRUE(back.interface.profile.empty());
  EXPECT_FALSE(back.base_files.has_value());
}

// Each refusal names the file and the dotted field.
void expect_refused(const std::function<void(InputJson&)>& damage, const std::string& message) {
  InputJson j = as_input(full_manifest().to_json());
  damage(j);
  try {
    Manifest::from_json(j, "out/pwmerge.json");
    FAIL() << "accepted: " << message;
  } catch (const Error& e) {
    EXPECT_EQ(e.category(), ErrorCategory::kFormat);
    EXPECT_NE(std::string(e.what()).find("out/pwmerge.json"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find(message), std::string::npos) << e.what();
  }
}

TEST(Manifest, MalformedFieldsAreRefusedByName) {
  expect_refused([](InputJson& j) { j.erase("outputs"); }, "field 'outputs' is missing");
  expect_refused([](InputJson& j) { j["merge"].erase("lambda"); }, "field 'merge.lambda' is missing");
  expect_refused([](InputJson& j) { j["format"] = "zip"; }, "field 'format' must be");
  expect_refused([](InputJson& j) { j["outputs"][0]["bytes"] = -1; }, "field 'outputs[].bytes' must be a non-negative integer");
  expect_refused([](InputJson& j) { j["interface"]["verified"] = "yes"; }, "field 'interface.verified' must be true or false");
  expect_refused([](InputJson& j) { j["interface"]["checks"] = "off"; }, "field 'interface.checks' must be");
  expect_refused([](InputJson& j) { j["interface"]["frozen_files"][0]["source"] = "elsewhere"; }, "field 'interface.frozen_files[].source'");
  expect_refused([](InputJson& j) { j["inputs"]["experts"] = InputJson::object(); }, "field 'inputs.experts' must be a list");
  expect_refused([](InputJson& j) { j["modules"][0].erase("rank"); }, "field 'modules[].rank' is missing");
}

TEST(Manifest, AFrozenFileWithoutASourceIsTheBases) {
  InputJson j = as_input(full_manifest().to_json());
  j["interface"]["frozen_files"][0].erase("source");
  EXPECT_EQ(Manifest::from_json(j, "pwmerge.json").interface.frozen_files[0].source, FrozenFileSource::kBase);
}

}  // namespace
}  // namespace pwmerge::test
