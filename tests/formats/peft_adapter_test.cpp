// Tests of PeftAdapter::open on hand-built adapter folders: key forms, module list, ranks,
// structural errors (with their category) and the "unsupported" list for constructs pwmerge
// reads but does not merge.
#include "util/test_util.h"

#include <pwmerge/error.h>
#include <pwmerge/formats/peft.h>

#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

namespace pwmerge::test {
namespace {
namespace fs = std::filesystem;

// A factor tensor of the given shape with deterministic values.
NamedTensor factor(const std::string& name, const Shape& shape, std::uint64_t seed = 1, Dtype dtype = Dtype::kF32) {
  std::uint64_t n = 1;
  for (auto d : shape) n *= d;
  std::vector<float> values(n);
  for (std::uint64_t i = 0; i < n; ++i) values[i] = static_cast<float>(seed) * 0.01f + static_cast<float>(i) * 0.001f;
  NamedTensor t{name, dtype, shape, std::vector<std::byte>(n * dtype_bits(dtype) / 8)};
  encode_from_float(dtype, values, t.bytes);
  return t;
}

// lora_A [r, in] + lora_B [out, r] of `module`, with the PEFT prefix and `infix` (".default" or "").
void add_pair(std::vector<NamedTensor>& tensors, const std::string& module, std::uint64_t r, std::uint64_t in,
              std::uint64_t out, const std::string& prefix = "base_model.model.", const std::string& infix = "") {
  tensors.push_back(factor(prefix + module + ".lora_A" + infix + ".weight", {r, in}, 1));
  tensors.push_back(factor(prefix + module + ".lora_B" + infix + ".weight", {out, r}, 2));
}

// Writes adapter_config.json and adapter_model.safetensors into dir/name and returns the folder.
std::string make_adapter(const TempDir& dir, const std::string& name, const std::string& config,
                         const std::vector<NamedTensor>& tensors) {
  const std::string folder = dir / name;
  fs::create_directories(folder);
  write_file(folder + "/adapter_config.json", config);
  write_safetensors(folder + "/adapter_model.safetensors", tensors);
  return folder;
}

bool has_problem_for(const PeftAdapter& a, const std::string& tensor, const std::string& needle) {
  return std::any_of(a.unsupported().begin(), a.unsupported().end(), [&](const AdapterProblem& p) {
    return p.tensor == tensor && p.message.find(needle) != std::string::npos;
  });
}

std::string describe(const PeftAdapter& a) {
  std::string s;
  for (const auto& p : a.unsupported()) s += "[" + p.tensor + "] " + p.message + "\n";
  return s;
}

// Expects require_mergeable() to throw kUnsupported naming `tensor` and the folder.
void expect_refused(const PeftAdapter& a, const std::string& tensor, const std::string& needle) {
  const Caught c = catch_error([&] { a.require_mergeable(); });
  ASSERT_TRUE(c.thrown);
  EXPECT_EQ(c.category, ErrorCategory::kUnsupported);
  EXPECT_EQ(c.tensor, tensor);
  EXPECT_EQ(c.path, a.folder());
  if (!tensor.empty()) {
    EXPECT_NE(c.what.find(tensor), std::string::npos) << c.what;
  }
  EXPECT_NE(c.what.find(needle), std::string::npos) << c.what;
}

const char* kQv = R"({"peft_type": "LORA", "r": 2, "lora_alpha": 4, "target_modules": ["q_proj", "v_proj"]})";

}  // namespace

// ---------------------------------------------------------------------------------------------
// Accepted key forms and the module list

TEST(PeftAdapter, OpensPrefixedKeys) {
  TempDir dir;
  std::vector<NamedTensor> t;
  add_pair(t, "model.layers.1.self_attn.q_proj", 2, 8, 6);
  add_pair(t, "model.layers.0.self_attn.v_proj", 2, 8, 4);
  add_pair(t, "model.layers.0.self_attn.q_proj", 2, 8, 6);
  const std::string folder = make_adapter(dir, "my-adapter", kQv, t);
  const PeftAdapter a = PeftAdapter::open(folder);
  EXPECT_EQ(a.folder(), folder);
  EXPECT_EQ(a.name(), "my-adapter");
  EXPECT_EQ(a.adapter_name(), "");
  EXPECT_EQ(a.config().r, 2u);
  EXPECT_EQ(a.weights().tensors().size(), 6u);
  ASSERT_EQ(a.modules().size(), 3u);
  EXPECT_EQ(a.modules()[0].module, "model.layers.0.self_attn.q_proj");
  EXPECT_EQ(a.modules()[1].module, "model.layers.0.self_attn.v_proj");
  EXPECT_EQ(a.modules()[2].module, "model.layers.1.self_attn.q_proj");
  for (const auto& m : a.modules()) {
    EXPECT_EQ(m.rank(), 2u);
    EXPECT_EQ(m.a->name, "base_model.model." + m.module + ".lora_A.weight");
    EXPECT_EQ(m.b->name, "base_model.model." + m.module + ".lora_B.weight");
  }
  const LoraModule* v = a.find("model.layers.0.self_attn.v_proj");
  ASSERT_NE(v, nullptr);
  EXPECT_EQ(v->a->shape, (Shape{2, 8}));
  EXPECT_EQ(v->b->shape, (Shape{4, 2}));
  EXPECT_EQ(a.find("model.layers.0.self_attn.k_proj"), nullptr);
  EXPECT_EQ(a.find("model.layers.0"), nullptr);
  EXPECT_EQ(a.find("base_model.model.model.layers.0.self_attn.v_proj"), nullptr);
  EXPECT_TRUE(a.saved_tensors().empty());
  EXPECT_TRUE(a.unsupported().empty()) << describe(a);
  EXPECT_NO_THROW(a.require_mergeable());
  // The factors' values come through the mapped file unchanged.
  const Eigen::MatrixXd b = read_matrix(a.weights(), v->b->name);
  EXPECT_FLOAT_EQ(static_cast<float>(b(1, 1)), 0.02f + 3 * 0.001f);
}

TEST(PeftAdapter, OpensUnprefixedKeys) {
  TempDir dir;
  std::vector<NamedTensor> t;
  add_pair(t, "model.layers.0.self_attn.q_proj", 2, 8, 6, "");
  const PeftAdapter a = PeftAdapter::open(make_adapter(dir, "a", kQv, t));
  ASSERT_EQ(a.modules().size(), 1u);
  EXPECT_EQ(a.modules()[0].module, "model.layers.0.self_attn.q_proj");
  EXPECT_NE(a.find("model.layers.0.self_attn.q_proj"), nullptr);
  EXPECT_TRUE(a.unsupported().empty()) << describe(a);
}

TEST(PeftAdapter, OpensKeysWithAdapterName) {
  TempDir dir;
  std::vector<NamedTensor> t;
  add_pair(t, "model.layers.0.self_attn.q_proj", 2, 8, 6, "base_model.model.", ".default");
  add_pair(t, "model.layers.0.self_attn.v_proj", 2, 8, 4, "base_model.model.", ".default");
  const PeftAdapter a = PeftAdapter::open(make_adapter(dir, "a", kQv, t));
  EXPECT_EQ(a.adapter_name(), "default");
  ASSERT_EQ(a.modules().size(), 2u);
  const LoraModule* q = a.find("model.layers.0.self_attn.q_proj");
  ASSERT_NE(q, nullptr);
  EXPECT_EQ(q->a->name, "base_model.model.model.layers.0.self_attn.q_proj.lora_A.default.weight");
  EXPECT_EQ(q->b->name, "base_model.model.model.layers.0.self_attn.q_proj.lora_B.default.weight");
  EXPECT_TRUE(a.unsupported().empty()) << describe(a);
}

TEST(PeftAdapter, RankPerModuleFollowsRankPattern) {
  TempDir dir;
  std::vector<NamedTensor> t;
  add_pair(t, "action_head.model.transformer_blocks.0.attn1.to_k", 4, 2048, 1536);
  add_pair(t, "action_head.model.transformer_blocks.1.attn1.to_k", 2, 1536, 1536);
  add_pair(t, "action_head.model.transformer_blocks.0.attn1.to_q", 4, 1536, 1536);
  const char* config = R"({"r": 4, "lora_alpha": 16, "target_modules": ["to_q", "to_k"],
    "rank_pattern": {"transformer_blocks\\.1\\.attn1\\.to_k": 2}})";
  const PeftAdapter a = PeftAdapter::open(make_adapter(dir, "a", config, t));
  ASSERT_EQ(a.modules().size(), 3u);
  EXPECT_EQ(a.find("action_head.model.transformer_blocks.0.attn1.to_k")->rank(), 4u);
  EXPECT_EQ(a.find("action_head.model.transformer_blocks.1.attn1.to_k")->rank(), 2u);
  EXPECT_EQ(a.find("action_head.model.transformer_blocks.0.attn1.to_q")->rank(), 4u);
  EXPECT_DOUBLE_EQ(a.config().scale_for("action_head.model.transformer_blocks.1.attn1.to_k"), 8.0);
  EXPECT_DOUBLE_EQ(a.config().scale_for("action_head.model.transformer_blocks.0.attn1.to_k"), 4.0);
  EXPECT_TRUE(a.unsupported().empty()) << describe(a);
  // A module that disagrees with its pattern's rank is refused.
  std::vector<NamedTensor> bad;
  add_pair(bad, "action_head.model.transformer_blocks.1.attn1.to_k", 4, 1536, 1536);
  const std::string folder = make_adapter(dir, "bad", config, bad);
  const Caught c = catch_error([&] { PeftAdapter::open(folder); });
  ASSERT_TRUE(c.thrown);
  EXPECT_EQ(c.category, ErrorCategory::kConfig) << c.what;
  EXPECT_NE(c.what.find("rank 4"), std::string::npos) << c.what;
  EXPECT_NE(c.what.find("rank 2"), std::string::npos) << c.what;
}

TEST(PeftAdapter, NameOfFolderWithTrailingSlash) {
  TempDir dir;
  std::vector<NamedTensor> t;
  add_pair(t, "m.q_proj", 2, 3, 3);
  make_adapter(dir, "expert-1", kQv, t);
  const PeftAdapter a = PeftAdapter::open(dir / "expert-1/");
  EXPECT_EQ(a.name(), "expert-1");
}

TEST(PeftAdapter, MovedAdapterKeepsValidTensorPointers) {
  TempDir dir;
  std::vector<NamedTensor> t;
  add_pair(t, "m.q_proj", 2, 3, 5);
  PeftAdapter a = PeftAdapter::open(make_adapter(dir, "a", kQv, t));
  PeftAdapter moved = std::move(a);
  const LoraModule* m = moved.find("m.q_proj");
  ASSERT_NE(m, nullptr);
  EXPECT_EQ(m->b->shape, (Shape{5, 2}));
  EXPECT_EQ(moved.weights().data(*m->b).size(), 5u * 2u * 4u);
}

// ---------------------------------------------------------------------------------------------
// Structural errors

TEST(PeftAdapter, LoraAWithoutLoraB) {
  TempDir dir;
  const std::string folder = make_adapter(dir, "a", kQv, {factor("base_model.model.m.q_proj.lora_A.weight", {2, 4})});
  const Caught c = catch_error([&] { PeftAdapter::open(folder); });
  ASSERT_TRUE(c.thrown);
  EXPECT_EQ(c.category, ErrorCategory::kFormat);
  EXPECT_EQ(c.tensor, "base_model.model.m.q_proj.lora_A.weight");
  EXPECT_NE(c.what.find("lora_B"), std::string::npos) << c.what;
}

TEST(PeftAdapter, LoraBWithoutLoraA) {
  TempDir dir;
  const std::string folder = make_adapter(dir, "a", kQv, {factor("base_model.model.m.q_proj.lora_B.weight", {4, 2})});
  const Caught c = catch_error([&] { PeftAdapter::open(folder); });
  ASSERT_TRUE(c.thrown);
  EXPECT_EQ(c.category, ErrorCategory::kFormat);
  EXPECT_EQ(c.tensor, "base_model.model.m.q_proj.lora_B.weight");
  EXPECT_NE(c.what.find("lora_A"), std::string::npos) << c.what;
}

TEST(PeftAdapter, RankMismatchBetweenAAndB) {
  TempDir dir;
  const std::string folder = make_adapter(dir, "a", kQv,
                                          {factor("base_model.model.m.q_proj.lora_A.weight", {2, 4}),
                                           factor("base_model.model.m.q_proj.lora_B.weight", {6, 3})});
  const Caught c = catch_error([&] { PeftAdapter::open(folder); });
  ASSERT_TRUE(c.thrown);
  EXPECT_EQ(c.category, ErrorCategory::kShape);
  EXPECT_EQ(c.tensor, "base_model.model.m.q_proj.lora_B.weight");
  EXPECT_NE(c.what.find("[6, 3]"), std::string::npos) << c.what;
  EXPECT_NE(c.what.find("[2, 4]"), std::string::npos) << c.what;
}

TEST(PeftAdapter, RankDifferentFromConfigR) {
  TempDir dir;
  std::vector<NamedTensor> t;
  add_pair(t, "m.q_proj", 4, 8, 8);  // config says r = 2
  const std::string folder = make_adapter(dir, "a", kQv, t);
  const Caught c = catch_error([&] { PeftAdapter::open(folder); });
  ASSERT_TRUE(c.thrown);
  EXPECT_EQ(c.category, ErrorCategory::kConfig);
  EXPECT_EQ(c.tensor, "base_model.model.m.q_proj.lora_A.weight");
  EXPECT_NE(c.what.find("rank 4"), std::string::npos) << c.what;
  EXPECT_NE(c.what.find("rank 2"), std::string::npos) << c.what;
}

TEST(PeftAdapter, OneDimensionalFactors) {
  TempDir dir;
  const std::string folder = make_adapter(dir, "a", kQv,
                                          {factor("base_model.model.m.q_proj.lora_A.weight", {8}),
                                           factor("base_model.model.m.q_proj.lora_B.weight", {8})});
  const Caught c = catch_error([&] { PeftAdapter::open(folder); });
  ASSERT_TRUE(c.thrown);
  EXPECT_EQ(c.category, ErrorCategory::kShape);
  EXPECT_NE(c.what.find("2-D"), std::string::npos) << c.what;
}

TEST(PeftAdapter, IntegerFactorsRefused) {
  TempDir dir;
  for (Dtype dtype : {Dtype::kI32, Dtype::kI8, Dtype::kU8}) {
    SCOPED_TRACE(std::string(dtype_name(dtype)));
    const std::string name = "int-" + std::string(dtype_name(dtype));
    NamedTensor a{"base_model.model.m.q_proj.lora_A.weight", dtype, {2, 4}, std::vector<std::byte>(8 * dtype_bits(dtype) / 8)};
    const std::string folder = make_adapter(dir, name, kQv, {a, factor("base_model.model.m.q_proj.lora_B.weight", {4, 2})});
    const Caught c = catch_error([&] { PeftAdapter::open(folder); });
    ASSERT_TRUE(c.thrown);
    EXPECT_EQ(c.category, ErrorCategory::kDtype);
    EXPECT_EQ(c.tensor, "base_model.model.m.q_proj.lora_A.weight");
    EXPECT_NE(c.what.find(std::string(dtype_name(dtype))), std::string::npos) << c.what;
  }
}

TEST(PeftAdapter, HalfPrecisionFactorsAccepted) {
  TempDir dir;
  for (Dtype dtype : {Dtype::kF16, Dtype::kBF16, Dtype::kF64}) {
    SCOPED_TRACE(std::string(dtype_name(dtype)));
    const std::string folder =
        make_adapter(dir, "f-" + std::string(dtype_name(dtype)), kQv,
                     {factor("base_model.model.m.q_proj.lora_A.weight", {2, 4}, 1, dtype),
                      factor("base_model.model.m.q_proj.lora_B.weight", {4, 2}, 2, dtype)});
    const PeftAdapter a = PeftAdapter::open(folder);
    ASSERT_EQ(a.modules().size(), 1u);
    EXPECT_EQ(a.modules()[0].a->dtype, dtype);
  }
}

TEST(PeftAdapter, TwoAdapterNamesInOneFile) {
  TempDir dir;
  const std::string folder = make_adapter(dir, "a", kQv,
                                          {factor("base_model.model.m.q_proj.lora_A.default.weight", {2, 4}),
                                           factor("base_model.model.m.q_proj.lora_B.default.weight", {4, 2}),
                                           factor("base_model.model.m.v_proj.lora_A.other.weight", {2, 4}),
                                           factor("base_model.model.m.v_proj.lora_B.other.weight", {4, 2})});
  const Caught c = catch_error([&] { PeftAdapter::open(folder); });
  ASSERT_TRUE(c.thrown);
  EXPECT_EQ(c.category, ErrorCategory::kFormat);
  EXPECT_NE(c.what.find("'default'"), std::string::npos) << c.what;
  EXPECT_NE(c.what.find("'other'"), std::string::npos) << c.what;
}

TEST(PeftAdapter, RepeatedFactorUnderTwoKeyForms) {
  TempDir dir;
  const std::string folder = make_adapter(dir, "a", kQv,
                                          {factor("base_model.model.m.q_proj.lora_A.weight", {2, 4}),
                                           factor("base_model.model.m.q_proj.lora_A.default.weight", {2, 4}),
                                           factor("base_model.model.m.q_proj.lora_B.weight", {4, 2})});
  const Caught c = catch_error([&] { PeftAdapter::open(folder); });
  ASSERT_TRUE(c.thrown);
  EXPECT_EQ(c.category, ErrorCategory::kFormat);
  EXPECT_NE(c.what.find("repeats lora_A"), std::string::npos) << c.what;
}

TEST(PeftAdapter, UnrecognisedLoraKeys) {
  TempDir dir;
  const std::vector<std::vector<NamedTensor>> cases = {
      {factor("base_model.model.m.q_proj.lora_C.weight", {2, 4})},
      {factor("base_model.model.m.q_proj.lora_A.default.extra.weight", {2, 4})},
      {factor("base_model.model.m.q_proj.lora_A.scale", {2, 4})},
      {factor("base_model.model.lora_A.weight", {2, 4})},
  };
  int i = 0;
  for (const auto& tensors : cases) {
    SCOPED_TRACE(tensors[0].name);
    const std::string folder = make_adapter(dir, "case" + std::to_string(i++), kQv, tensors);
    const Caught c = catch_error([&] { PeftAdapter::open(folder); });
    ASSERT_TRUE(c.thrown);
    EXPECT_EQ(c.category, ErrorCategory::kFormat) << c.what;
    EXPECT_EQ(c.tensor, tensors[0].name);
  }
}

TEST(PeftAdapter, MissingFiles) {
  TempDir dir;
  {  // not a folder
    const Caught c = catch_error([&] { PeftAdapter::open(dir / "absent"); });
    ASSERT_TRUE(c.thrown);
    EXPECT_EQ(c.category, ErrorCategory::kIo);
  }
  {  // no adapter_model.safetensors
    write_file(dir / "no-weights/adapter_config.json", std::string(kQv));
    const Caught c = catch_error([&] { PeftAdapter::open(dir / "no-weights"); });
    ASSERT_TRUE(c.thrown);
    EXPECT_EQ(c.category, ErrorCategory::kFormat);
    EXPECT_NE(c.what.find("adapter_model.safetensors"), std::string::npos) << c.what;
  }
  {  // adapter_model.bin only
    write_file(dir / "bin-only/adapter_config.json", std::string(kQv));
    write_file(dir / "bin-only/adapter_model.bin", std::string("PK\x03\x04 not really a pickle"));
    const Caught c = catch_error([&] { PeftAdapter::open(dir / "bin-only"); });
    ASSERT_TRUE(c.thrown);
    EXPECT_EQ(c.category, ErrorCategory::kUnsupported);
    EXPECT_NE(c.what.find("adapter_model.bin"), std::string::npos) << c.what;
  }
  {  // no adapter_config.json
    fs::create_directories(dir / "no-config");
    write_safetensors(dir / "no-config/adapter_model.safetensors", {factor("x", {1})});
    const Caught c = catch_error([&] { PeftAdapter::open(dir / "no-config"); });
    ASSERT_TRUE(c.thrown);
    EXPECT_EQ(c.category, ErrorCategory::kFormat);
    EXPECT_NE(c.what.find("adapter_config.json"), std::string::npos) << c.what;
  }
  {  // invalid config inside a folder: kConfig naming the config file
    std::vector<NamedTensor> t;
    add_pair(t, "m.q_proj", 2, 4, 4);
    const std::string folder = make_adapter(dir, "bad-config", R"({"r": 2, "bias": "some"})", t);
    const Caught c = catch_error([&] { PeftAdapter::open(folder); });
    ASSERT_TRUE(c.thrown);
    EXPECT_EQ(c.category, ErrorCategory::kConfig);
    EXPECT_NE(c.what.find(folder + "/adapter_config.json"), std::string::npos) << c.what;
  }
}

// ---------------------------------------------------------------------------------------------
// Readable but not mergeable: unsupported() and require_mergeable()

TEST(PeftAdapter, DoraMagnitudeVector) {
  TempDir dir;
  std::vector<NamedTensor> t;
  add_pair(t, "m.q_proj", 2, 4, 6);
  t.push_back(factor("base_model.model.m.q_proj.lora_magnitude_vector", {6}));
  {  // the magnitude vector alone
    const PeftAdapter a = PeftAdapter::open(make_adapter(dir, "vec", kQv, t));
    EXPECT_EQ(a.modules().size(), 1u);
    ASSERT_EQ(a.unsupported().size(), 1u) << describe(a);
    EXPECT_TRUE(has_problem_for(a, "base_model.model.m.q_proj.lora_magnitude_vector", "DoRA"));
    expect_refused(a, "base_model.model.m.q_proj.lora_magnitude_vector", "DoRA");
  }
  {  // with use_dora in the config
    const PeftAdapter a = PeftAdapter::open(
        make_adapter(dir, "dora", R"({"r": 2, "lora_alpha": 4, "target_modules": ["q_proj"], "use_dora": true})", t));
    EXPECT_TRUE(has_problem_for(a, "", "use_dora"));
    EXPECT_TRUE(has_problem_for(a, "base_model.model.m.q_proj.lora_magnitude_vector", "DoRA"));
    expect_refused(a, "", "use_dora");
  }
}

TEST(PeftAdapter, LoraBias) {
  TempDir dir;
  std::vector<NamedTensor> t;
  add_pair(t, "m.q_proj", 2, 4, 6);
  t.push_back(factor("base_model.model.m.q_proj.lora_B.bias", {6}));
  {
    const PeftAdapter a = PeftAdapter::open(make_adapter(dir, "tensor", kQv, t));
    ASSERT_EQ(a.unsupported().size(), 1u) << describe(a);
    EXPECT_TRUE(has_problem_for(a, "base_model.model.m.q_proj.lora_B.bias", "bias"));
    ASSERT_NE(a.find("m.q_proj"), nullptr);
    EXPECT_EQ(a.find("m.q_proj")->b->name, "base_model.model.m.q_proj.lora_B.weight");
    expect_refused(a, "base_model.model.m.q_proj.lora_B.bias", "lora_B bias");
  }
  {
    const PeftAdapter a = PeftAdapter::open(
        make_adapter(dir, "flag", R"({"r": 2, "lora_alpha": 4, "target_modules": ["q_proj"], "lora_bias": true})", t));
    EXPECT_TRUE(has_problem_for(a, "", "lora_bias"));
    EXPECT_TRUE(has_problem_for(a, "base_model.model.m.q_proj.lora_B.bias", "bias"));
  }
}

TEST(PeftAdapter, BiasAllOrLoraOnly) {
  TempDir dir;
  std::vector<NamedTensor> t;
  add_pair(t, "m.q_proj", 2, 4, 6);
  for (const char* bias : {"all", "lora_only"}) {
    SCOPED_TRACE(bias);
    const std::string config = std::string(R"({"r": 2, "target_modules": ["q_proj"], "bias": ")") + bias + "\"}";
    // No bias tensor saved: the file is a plain LoRA and merges.
    const PeftAdapter plain = PeftAdapter::open(make_adapter(dir, std::string(bias) + "-plain", config, t));
    EXPECT_TRUE(plain.unsupported().empty()) << describe(plain);
    // The trained bias saved beside the factors is a full tensor: refused, naming it.
    std::vector<NamedTensor> with_bias = t;
    with_bias.push_back(factor("base_model.model.m.q_proj.bias", {6}));
    const PeftAdapter a = PeftAdapter::open(make_adapter(dir, bias, config, with_bias));
    EXPECT_TRUE(has_problem_for(a, "base_model.model.m.q_proj.bias", "trained bias")) << describe(a);
    expect_refused(a, "base_model.model.m.q_proj.bias", "bias");
  }
}

TEST(PeftAdapter, EmbeddingLora) {
  TempDir dir;
  std::vector<NamedTensor> t;
  add_pair(t, "m.q_proj", 2, 4, 6);
  t.push_back(factor("base_model.model.model.embed_tokens.lora_embedding_A", {2, 100}));
  t.push_back(factor("base_model.model.model.embed_tokens.lora_embedding_B", {16, 2}));
  const PeftAdapter a = PeftAdapter::open(
      make_adapter(dir, "a", R"({"r": 2, "target_modules": ["q_proj", "embed_tokens"]})", t));
  ASSERT_EQ(a.modules().size(), 1u);
  EXPECT_EQ(a.find("model.embed_tokens"), nullptr);
  EXPECT_TRUE(has_problem_for(a, "base_model.model.model.embed_tokens.lora_embedding_A", "embedding"));
  EXPECT_TRUE(has_problem_for(a, "base_model.model.model.embed_tokens.lora_embedding_B", "embedding"));
  EXPECT_EQ(a.unsupported().size(), 2u) << describe(a);
  const Caught c = catch_error([&] { a.require_mergeable(); });
  ASSERT_TRUE(c.thrown);
  EXPECT_EQ(c.category, ErrorCategory::kUnsupported);
  EXPECT_NE(c.tensor.find("lora_embedding_"), std::string::npos) << c.what;
}

TEST(PeftAdapter, ConvolutionFactors) {
  TempDir dir;
  std::vector<NamedTensor> t;
  add_pair(t, "m.q_proj", 2, 4, 6);
  t.push_back(factor("base_model.model.unet.conv_in.lora_A.weight", {2, 4, 3, 3}));
  t.push_back(factor("base_model.model.unet.conv_in.lora_B.weight", {8, 2, 1, 1}));
  const PeftAdapter a = PeftAdapter::open(
      make_adapter(dir, "a", R"({"r": 2, "target_modules": ["q_proj", "conv_in"]})", t));
  ASSERT_EQ(a.modules().size(), 1u);
  EXPECT_EQ(a.find("unet.conv_in"), nullptr);
  ASSERT_EQ(a.unsupported().size(), 1u) << describe(a);
  EXPECT_TRUE(has_problem_for(a, "base_model.model.unet.conv_in.lora_A.weight", "convolution"));
  expect_refused(a, "base_model.model.unet.conv_in.lora_A.weight", "convolution");
}

TEST(PeftAdapter, ModulesToSaveFullTensors) {
  TempDir dir;
  std::vector<NamedTensor> t;
  add_pair(t, "m.q_proj", 2, 4, 6);
  t.push_back(factor("base_model.model.classifier.weight", {3, 4}));
  t.push_back(factor("base_model.model.classifier.bias", {3}));
  t.push_back(factor("base_model.model.extra.norm.weight", {4}));
  const PeftAdapter a = PeftAdapter::open(
      make_adapter(dir, "a", R"({"r": 2, "target_modules": ["q_proj"], "modules_to_save": ["classifier"]})", t));
  ASSERT_EQ(a.modules().size(), 1u);
  ASSERT_EQ(a.saved_tensors().size(), 3u);
  std::vector<std::string> saved;
  for (const auto& s : a.saved_tensors()) {
    saved.push_back(s.name);
    ASSERT_NE(s.tensor, nullptr);
    EXPECT_EQ(s.tensor->name, "base_model.model." + s.name);
  }
  std::sort(saved.begin(), saved.end());
  EXPECT_EQ(saved, (std::vector<std::string>{"classifier.bias", "classifier.weight", "extra.norm.weight"}));
  EXPECT_EQ(a.unsupported().size(), 3u) << describe(a);
  EXPECT_TRUE(has_problem_for(a, "base_model.model.classifier.weight", "modules_to_save"));
  EXPECT_TRUE(has_problem_for(a, "base_model.model.classifier.bias", "modules_to_save"));
  EXPECT_TRUE(has_problem_for(a, "base_model.model.extra.norm.weight", "full tensor extra.norm.weight"));
  EXPECT_FALSE(has_problem_for(a, "base_model.model.extra.norm.weight", "modules_to_save"));
  const Caught c = catch_error([&] { a.require_mergeable(); });
  ASSERT_TRUE(c.thrown);
  EXPECT_EQ(c.category, ErrorCategory::kUnsupported);
  EXPECT_EQ(c.tensor.rfind("base_model.model.", 0), 0u) << c.what;
}

TEST(PeftAdapter, InitLoraWeightsThatChangeTheBase) {
  TempDir dir;
  std::vector<NamedTensor> t;
  add_pair(t, "m.q_proj", 2, 4, 6);
  for (const char* init : {"pissa", "pissa_niter_16", "olora", "corda", "loftq"}) {
    SCOPED_TRACE(init);
    const std::string config = std::string(R"({"r": 2, "target_modules": ["q_proj"], "init_lora_weights": ")") + init + "\"}";
    const PeftAdapter a = PeftAdapter::open(make_adapter(dir, init, config, t));
    ASSERT_EQ(a.unsupported().size(), 1u) << describe(a);
    EXPECT_TRUE(has_problem_for(a, "", init));
    expect_refused(a, "", init);
  }
  for (const char* init : {"gaussian", "eva", "true", "false"}) {
    SCOPED_TRACE(init);
    const std::string config = std::string(R"({"r": 2, "target_modules": ["q_proj"], "init_lora_weights": ")") + init + "\"}";
    const PeftAdapter a = PeftAdapter::open(make_adapter(dir, std::string("ok-") + init, config, t));
    EXPECT_TRUE(a.unsupported().empty()) << describe(a);
  }
}

TEST(PeftAdapter, ModuleNotSelectedByTargetModules) {
  TempDir dir;
  std::vector<NamedTensor> t;
  add_pair(t, "model.layers.0.self_attn.q_proj", 2, 4, 6);
  add_pair(t, "model.layers.0.self_attn.k_proj", 2, 4, 6);
  add_pair(t, "model.layers.1.self_attn.q_proj", 2, 4, 6);
  {
    const PeftAdapter a = PeftAdapter::open(make_adapter(dir, "list", R"({"r": 2, "target_modules": ["q_proj"]})", t));
    EXPECT_EQ(a.modules().size(), 3u);  // still read, so inspect can show it
    ASSERT_EQ(a.unsupported().size(), 1u) << describe(a);
    EXPECT_TRUE(has_problem_for(a, "base_model.model.model.layers.0.self_attn.k_proj.lora_A.weight", "target_modules"));
    expect_refused(a, "base_model.model.model.layers.0.self_attn.k_proj.lora_A.weight", "model.layers.0.self_attn.k_proj");
  }
  {  // layers_to_transform leaves layer 1 out
    const PeftAdapter a = PeftAdapter::open(
        make_adapter(dir, "layers", R"({"r": 2, "target_modules": ["q_proj", "k_proj"], "layers_to_transform": [0]})", t));
    ASSERT_EQ(a.unsupported().size(), 1u) << describe(a);
    EXPECT_TRUE(has_problem_for(a, "base_model.model.model.layers.1.self_attn.q_proj.lora_A.weight", "layers_to_transform"));
  }
  {  // exclude_modules removes k_proj
    const PeftAdapter a = PeftAdapter::open(make_adapter(
        dir, "exclude", R"({"r": 2, "target_modules": "all-linear", "exclude_modules": ["k_proj"]})", t));
    ASSERT_EQ(a.unsupported().size(), 1u) << describe(a);
    EXPECT_TRUE(has_problem_for(a, "base_model.model.model.layers.0.self_attn.k_proj.lora_A.weight", "exclude_modules"));
  }
  {  // no target_modules at all: nothing is selected
    const PeftAdapter a = PeftAdapter::open(make_adapter(dir, "none", R"({"r": 2})", t));
    EXPECT_EQ(a.unsupported().size(), 3u) << describe(a);
  }
}

TEST(PeftAdapter, LoraInsidePeftWrappers) {
  TempDir dir;
  std::vector<NamedTensor> t;
  add_pair(t, "classifier", 2, 4, 3);
  add_pair(t, "classifier.modules_to_save", 2, 4, 3);
  add_pair(t, "classifier.original_module", 2, 4, 3);
  add_pair(t, "m.q_proj.base_layer", 2, 4, 3);
  const PeftAdapter a = PeftAdapter::open(make_adapter(dir, "a", R"({"r": 2, "target_modules": ".*classifier.*|.*q_proj.*"})", t));
  ASSERT_EQ(a.modules().size(), 1u);
  EXPECT_NE(a.find("classifier"), nullptr);
  EXPECT_EQ(a.find("classifier.modules_to_save"), nullptr);
  EXPECT_EQ(a.unsupported().size(), 3u) << describe(a);
  for (const char* m : {"classifier.modules_to_save", "classifier.original_module", "m.q_proj.base_layer"})
    EXPECT_TRUE(has_problem_for(a, "base_model.model." + std::string(m) + ".lora_A.weight", "wrapper")) << m;
}

}  // namespace pwmerge::test
