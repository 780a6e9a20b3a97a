// PeftAdapter::open on the real public adapters of shared/fixtures/real-adapters. The expected
// values (module counts, r, alpha, dtype, targets, saved heads) are taken from SOURCES.md; the
// factor shapes from the documented base architectures.
#include "util/test_util.h"

#include <pwmerge/error.h>
#include <pwmerge/formats/json.h>
#include <pwmerge/formats/peft.h>

#include <gtest/gtest.h>

#include <algorithm>
#include <bit>
#include <cctype>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>
#include <string>
#include <vector>

namespace pwmerge::test {
namespace {
namespace fs = std::filesystem;

const std::string kFixtures = PWMERGE_FIXTURES_DIR;

bool fixtures_present() { return fs::is_directory(kFixtures) && fs::exists(fs::path(kFixtures) / "SOURCES.md"); }

#define SKIP_WITHOUT_FIXTURES() \
  if (!fixtures_present()) GTEST_SKIP() << "real adapter fixtures not found at " << kFixtures

// Factor shape of the modules whose key ends with `suffix` (dotted-segment suffix):
// lora_A [r, in], lora_B [out, r].
struct ModuleShape {
  std::string suffix;
  std::uint64_t in;
  std::uint64_t out;
};

struct Expected {
  std::string folder;
  std::size_t tensors;
  std::size_t modules;  // LoRA modules pwmerge can place (modules())
  std::uint64_t r;
  double alpha;
  double scale;  // alpha / r as SOURCES.md states it
  Dtype dtype;
  std::set<std::string> targets;  // target_modules entries (list), or the regex string
  bool fan_in_fan_out;
  std::vector<ModuleShape> shapes;
  std::vector<std::string> saved;        // saved_tensors() names, sorted
  std::vector<std::string> unsupported;  // unsupported() tensor keys, sorted ("" = config-level)
};

// Architectures (SOURCES.md merge groups, HF configs of the base models).
const std::vector<ModuleShape> kGemmaQkvo = {{"q_proj", 640, 1024}, {"k_proj", 640, 256}, {"v_proj", 640, 256}, {"o_proj", 1024, 640}};
const std::vector<ModuleShape> kGemmaQv = {{"q_proj", 640, 1024}, {"v_proj", 640, 256}};
const std::vector<ModuleShape> kTinyLlamaQv = {{"q_proj", 2048, 2048}, {"v_proj", 2048, 256}};  // 4 KV heads x 64
const std::vector<ModuleShape> kDistilbertQv = {{"q_lin", 768, 768}, {"v_lin", 768, 768}};
const std::vector<ModuleShape> kBertQv = {{"query", 768, 768}, {"value", 768, 768}};
const std::vector<std::string> kDistilbertHead = {"classifier.bias", "classifier.weight", "pre_classifier.bias",
                                                  "pre_classifier.weight"};
const std::vector<std::string> kBertHead = {"classifier.bias", "classifier.weight"};

std::vector<std::string> prefixed(const std::vector<std::string>& names) {
  std::vector<std::string> out;
  for (const auto& n : names) out.push_back("base_model.model." + n);
  return out;
}

const std::vector<Expected>& table() {
  static const std::vector<Expected> t = {
      {"ao-wei-gemma3-270m-svg-adapter", 144, 72, 4, 16, 4.0, Dtype::kF32, {"o_proj", "q_proj", "v_proj", "k_proj"}, false, kGemmaQkvo, {}, {}},
      {"ao-wei-gemma3-270m-svg-seed123", 144, 72, 4, 16, 4.0, Dtype::kF32, {"q_proj", "o_proj", "k_proj", "v_proj"}, false, kGemmaQkvo, {}, {}},
      {"fanyihan-max-gemma3-270m-logo", 72, 36, 8, 32, 4.0, Dtype::kF32, {"q_proj", "v_proj"}, false, kGemmaQv, {}, {}},
      {"0112ly-gemma3-270m-logo", 72, 36, 4, 4, 1.0, Dtype::kF32, {"v_proj", "q_proj"}, false, kGemmaQv, {}, {}},
      {"justbautista-tinyllama-emotion", 88, 44, 4, 8, 2.0, Dtype::kF32, {"v_proj", "q_proj"}, false, kTinyLlamaQv, {}, {}},
      {"justbautista-tinyllama-therapist", 88, 44, 4, 8, 2.0, Dtype::kF32, {"v_proj", "q_proj"}, false, kTinyLlamaQv, {}, {}},
      {"tashu014-distilbert-imdb", 28, 12, 8, 16, 2.0, Dtype::kF32, {"v_lin", "q_lin"}, false, kDistilbertQv,
       kDistilbertHead, prefixed(kDistilbertHead)},
      {"karangarg01-distilbert-hate-speech", 28, 12, 8, 16, 2.0, Dtype::kF32, {"v_lin", "q_lin"}, false, kDistilbertQv,
       kDistilbertHead, prefixed(kDistilbertHead)},
      {"vinil30-distilbert-selfheal", 24, 12, 8, 16, 2.0, Dtype::kF32, {"q_lin", "v_lin"}, false, kDistilbertQv, {}, {}},
      // Edge case: LoRA on the SEQ_CLS head, nested in PEFT's ModulesToSaveWrapper. Only the
      // plain classifier.lora_A/B pair is a placeable module; the wrapped pairs and the full
      // tensors are refused.
      {"kuntya-distilbert-classifier-lora", 10, 1, 8, 32, 4.0, Dtype::kF32, {"classifier"}, false, {{"classifier", 768, 6}},
       {"classifier.base_layer.bias", "classifier.base_layer.weight", "pre_classifier.bias", "pre_classifier.weight"},
       {"base_model.model.classifier.base_layer.bias", "base_model.model.classifier.base_layer.weight",
        "base_model.model.classifier.modules_to_save.lora_A.weight", "base_model.model.classifier.original_module.lora_A.weight",
        "base_model.model.pre_classifier.bias", "base_model.model.pre_classifier.weight"}},
      {"hareshjethani-bert-base-uncased", 50, 24, 8, 32, 4.0, Dtype::kF32, {"query", "value"}, false, kBertQv, kBertHead,
       prefixed(kBertHead)},
      {"brnn043-bert-base-uncased-emotion", 50, 24, 8, 32, 4.0, Dtype::kF32, {"value", "query"}, false, kBertQv, kBertHead,
       prefixed(kBertHead)},
      // GPT-2 Conv1D stores weights [in, out]; PEFT's lora_A is still [r, in], lora_B [out, r].
      {"ybriz-gpt2-seqcls", 25, 12, 8, 32, 4.0, Dtype::kF32, {"c_attn"}, true, {{"c_attn", 768, 2304}}, {"score.weight"},
       {"base_model.model.score.weight"}},
      {"shahid-mo-distilgpt2-sft", 24, 12, 16, 32, 2.0, Dtype::kF32, {"attn.c_attn", "attn.c_proj"}, true,
       {{"attn.c_attn", 768, 2304}, {"attn.c_proj", 768, 768}}, {}, {}},
      // tiny-gpt2: hidden 2, MLP 8; c_proj matches attn.c_proj and mlp.c_proj. Config bias is
      // "lora_only" but no bias tensor was saved, so the file is a plain, mergeable LoRA.
      {"ironhack-pr127-tiny-gpt2", 12, 6, 4, 1, 0.25, Dtype::kF32, {"c_attn", "c_proj"}, true,
       {{"attn.c_attn", 2, 6}, {"attn.c_proj", 2, 2}, {"mlp.c_proj", 8, 2}}, {}, {}},
      {"guilhermmeabreu-opt-125m-bf16", 48, 24, 16, 32, 2.0, Dtype::kBF16, {"q_proj", "v_proj"}, false,
       {{"q_proj", 768, 768}, {"v_proj", 768, 768}}, {}, {}},
      {"bk7195-open-calm-1b-fp16", 48, 24, 1, 32, 32.0, Dtype::kF16, {"query_key_value"}, false, {{"query_key_value", 2048, 6144}}, {}, {}},
      {"apurvandroid-t5-small-summarizer", 72, 36, 8, 16, 2.0, Dtype::kF32, {"v", "q"}, false, {{"q", 512, 512}, {"v", 512, 512}}, {}, {}},
      {"trungmac07-bert-base-cased-r1", 50, 24, 1, 1, 1.0, Dtype::kF32, {"query", "value"}, false, kBertQv, kBertHead,
       prefixed(kBertHead)},
  };
  return t;
}

bool ends_with_segment(const std::string& key, const std::string& suffix) {
  return key == suffix ||
         (key.size() > suffix.size() && key.compare(key.size() - suffix.size(), suffix.size(), suffix) == 0 &&
          key[key.size() - suffix.size() - 1] == '.');
}

std::vector<float> decode(const PeftAdapter& a, const TensorInfo& t) {
  std::vector<float> v(t.numel());
  decode_to_float(t.dtype, a.weights().data(t), v);
  return v;
}

// Independent reading of one tensor's raw bytes: header length, JSON header, data offsets.
std::vector<std::uint8_t> raw_tensor_bytes(const std::string& file, const std::string& name) {
  std::ifstream f(file, std::ios::binary);
  std::vector<std::uint8_t> bytes((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  std::uint64_t n = 0;
  for (int i = 7; i >= 0; --i) n = (n << 8) | bytes.at(static_cast<std::size_t>(i));
  const auto header = nlohmann::json::parse(std::string(bytes.begin() + 8, bytes.begin() + 8 + static_cast<std::ptrdiff_t>(n)));
  const auto begin = header.at(name).at("data_offsets").at(0).get<std::size_t>();
  const auto end = header.at(name).at("data_offsets").at(1).get<std::size_t>();
  const std::size_t base = 8 + n;
  return {bytes.begin() + static_cast<std::ptrdiff_t>(base + begin), bytes.begin() + static_cast<std::ptrdiff_t>(base + end)};
}

// IEEE half -> float, written out here independently of the library.
float half_to_float(std::uint16_t h) {
  const int sign = (h >> 15) & 1;
  const int exponent = (h >> 10) & 0x1F;
  const int mantissa = h & 0x3FF;
  double value;
  if (exponent == 0) value = std::ldexp(mantissa, -24);
  else if (exponent == 31) value = mantissa ? std::nan("") : INFINITY;
  else value = std::ldexp(1024 + mantissa, exponent - 25);
  return static_cast<float>(sign ? -value : value);
}

class PeftRealAdapter : public ::testing::TestWithParam<Expected> {};

std::string param_name(const ::testing::TestParamInfo<Expected>& info) {
  std::string s = info.param.folder;
  for (char& c : s)
    if (!std::isalnum(static_cast<unsigned char>(c))) c = '_';
  return s;
}

}  // namespace

TEST(PeftRealAdapters, TableCoversEveryFixtureFolder) {
  SKIP_WITHOUT_FIXTURES();
  std::set<std::string> on_disk, in_table;
  for (const auto& e : fs::directory_iterator(kFixtures))
    if (e.is_directory()) on_disk.insert(e.path().filename().string());
  for (const auto& e : table()) in_table.insert(e.folder);
  EXPECT_EQ(on_disk, in_table);
}

TEST_P(PeftRealAdapter, OpensAndMatchesSources) {
  SKIP_WITHOUT_FIXTURES();
  const Expected& x = GetParam();
  const PeftAdapter a = PeftAdapter::open(kFixtures + "/" + x.folder);
  EXPECT_EQ(a.name(), x.folder);
  EXPECT_EQ(a.adapter_name(), "");
  EXPECT_EQ(a.weights().tensors().size(), x.tensors);
  EXPECT_EQ(a.modules().size(), x.modules);
  const AdapterConfig& c = a.config();
  EXPECT_EQ(c.peft_type, "LORA");
  EXPECT_EQ(c.r, x.r);
  EXPECT_EQ(c.lora_alpha, x.alpha);
  EXPECT_FALSE(c.use_rslora);
  EXPECT_FALSE(c.use_dora);
  EXPECT_TRUE(c.rank_pattern.empty());
  EXPECT_TRUE(c.alpha_pattern.empty());
  EXPECT_EQ(c.fan_in_fan_out, x.fan_in_fan_out);
  if (c.target_modules.kind == ModuleSelector::Kind::kRegex) {
    EXPECT_EQ(std::set<std::string>{c.target_modules.regex}, x.targets);
  } else {
    EXPECT_EQ(c.target_modules.kind, ModuleSelector::Kind::kList);
    EXPECT_EQ(std::set<std::string>(c.target_modules.names.begin(), c.target_modules.names.end()), x.targets);
  }
  for (const auto& t : a.weights().tensors()) EXPECT_EQ(t.dtype, x.dtype) << t.name;
}

TEST_P(PeftRealAdapter, ModulesRankScaleAndShapes) {
  SKIP_WITHOUT_FIXTURES();
  const Expected& x = GetParam();
  const PeftAdapter a = PeftAdapter::open(kFixtures + "/" + x.folder);
  std::map<std::string, std::size_t> per_shape;
  for (const auto& m : a.modules()) {
    SCOPED_TRACE(m.module);
    EXPECT_EQ(m.rank(), x.r);
    EXPECT_DOUBLE_EQ(a.config().scale_for(m.module), x.scale);
    EXPECT_DOUBLE_EQ(x.alpha / static_cast<double>(x.r), x.scale);
    EXPECT_TRUE(a.config().targets(m.module));
    EXPECT_EQ(a.find(m.module), &m);
    EXPECT_EQ(m.a->name, "base_model.model." + m.module + ".lora_A.weight");
    EXPECT_EQ(m.b->name, "base_model.model." + m.module + ".lora_B.weight");
    std::vector<const ModuleShape*> matching;
    for (const auto& s : x.shapes)
      if (ends_with_segment(m.module, s.suffix)) matching.push_back(&s);
    ASSERT_EQ(matching.size(), 1u) << "module matches " << matching.size() << " documented suffixes";
    const ModuleShape& s = *matching[0];
    EXPECT_EQ(m.a->shape, (Shape{x.r, s.in}));
    EXPECT_EQ(m.b->shape, (Shape{s.out, x.r}));
    ++per_shape[s.suffix];
  }
  // Every documented target appears, equally often (one per layer / attention block).
  ASSERT_EQ(per_shape.size(), x.shapes.size());
  for (const auto& [suffix, count] : per_shape) EXPECT_EQ(count, x.modules / x.shapes.size()) << suffix;
  EXPECT_TRUE(std::is_sorted(a.modules().begin(), a.modules().end(),
                             [](const LoraModule& l, const LoraModule& r) { return l.module < r.module; }));
}

TEST_P(PeftRealAdapter, SavedTensorsAndMergeability) {
  SKIP_WITHOUT_FIXTURES();
  const Expected& x = GetParam();
  const PeftAdapter a = PeftAdapter::open(kFixtures + "/" + x.folder);
  std::vector<std::string> saved;
  for (const auto& s : a.saved_tensors()) saved.push_back(s.name);
  std::sort(saved.begin(), saved.end());
  EXPECT_EQ(saved, x.saved);
  std::vector<std::string> problems;
  for (const auto& p : a.unsupported()) problems.push_back(p.tensor);
  std::sort(problems.begin(), problems.end());
  EXPECT_EQ(problems, x.unsupported);
  if (x.unsupported.empty()) {
    EXPECT_NO_THROW(a.require_mergeable());
  } else {
    try {
      a.require_mergeable();
      ADD_FAILURE() << "require_mergeable() accepted " << x.folder;
    } catch (const Error& e) {
      EXPECT_EQ(e.category(), ErrorCategory::kUnsupported);
      EXPECT_EQ(e.tensor(), a.unsupported().front().tensor);
    }
  }
}

TEST_P(PeftRealAdapter, FactorsDecodeToFiniteNonZeroValues) {
  SKIP_WITHOUT_FIXTURES();
  const Expected& x = GetParam();
  const PeftAdapter a = PeftAdapter::open(kFixtures + "/" + x.folder);
  for (const auto& m : a.modules()) {
    for (const TensorInfo* t : {m.a, m.b}) {
      const std::vector<float> v = decode(a, *t);
      ASSERT_TRUE(std::all_of(v.begin(), v.end(), [](float f) { return std::isfinite(f); })) << t->name;
    }
    // Trained adapters (SOURCES.md checked that every lora_B is non-zero).
    const std::vector<float> b = decode(a, *m.b);
    EXPECT_TRUE(std::any_of(b.begin(), b.end(), [](float f) { return f != 0.0f; })) << m.b->name;
  }
}

INSTANTIATE_TEST_SUITE_P(Fixtures, PeftRealAdapter, ::testing::ValuesIn(table()), param_name);

TEST(PeftRealAdapters, SeqClsHeadsAreSavedTensors) {
  SKIP_WITHOUT_FIXTURES();
  struct Head {
    const char* folder;
    const char* tensor;
    Shape shape;
  };
  for (const Head& h : {Head{"tashu014-distilbert-imdb", "classifier.weight", {2, 768}},
                        Head{"karangarg01-distilbert-hate-speech", "classifier.weight", {2, 768}},
                        Head{"hareshjethani-bert-base-uncased", "classifier.weight", {2, 768}},
                        Head{"brnn043-bert-base-uncased-emotion", "classifier.weight", {6, 768}},
                        Head{"brnn043-bert-base-uncased-emotion", "classifier.bias", {6}},
                        Head{"trungmac07-bert-base-cased-r1", "classifier.weight", {2, 768}},
                        Head{"ybriz-gpt2-seqcls", "score.weight", {2, 768}}}) {
    SCOPED_TRACE(std::string(h.folder) + " " + h.tensor);
    const PeftAdapter a = PeftAdapter::open(kFixtures + "/" + h.folder);
    EXPECT_EQ(a.config().task_type, "SEQ_CLS");
    const auto it = std::find_if(a.saved_tensors().begin(), a.saved_tensors().end(),
                                 [&](const SavedTensor& s) { return s.name == h.tensor; });
    ASSERT_NE(it, a.saved_tensors().end());
    EXPECT_EQ(it->tensor->shape, h.shape);
    EXPECT_TRUE(a.config().saves_module_of(h.tensor));
    const std::string key = std::string("base_model.model.") + h.tensor;
    const auto p = std::find_if(a.unsupported().begin(), a.unsupported().end(),
                                [&](const AdapterProblem& q) { return q.tensor == key; });
    ASSERT_NE(p, a.unsupported().end());
    EXPECT_NE(p->message.find("modules_to_save"), std::string::npos) << p->message;
  }
}

TEST(PeftRealAdapters, KuntyaEdgeCaseExplainsWhyNotMergeable) {
  SKIP_WITHOUT_FIXTURES();
  const PeftAdapter a = PeftAdapter::open(kFixtures + "/kuntya-distilbert-classifier-lora");
  EXPECT_EQ(a.config().target_modules.kind, ModuleSelector::Kind::kRegex);
  EXPECT_EQ(a.config().target_modules.regex, "classifier");
  const LoraModule* head = a.find("classifier");
  ASSERT_NE(head, nullptr);
  EXPECT_EQ(head->a->shape, (Shape{8, 768}));
  EXPECT_EQ(head->b->shape, (Shape{6, 8}));
  EXPECT_EQ(a.find("classifier.modules_to_save"), nullptr);
  EXPECT_EQ(a.find("classifier.original_module"), nullptr);
  auto message_of = [&](const std::string& tensor) {
    for (const auto& p : a.unsupported())
      if (p.tensor == tensor) return p.message;
    return std::string();
  };
  EXPECT_NE(message_of("base_model.model.classifier.modules_to_save.lora_A.weight").find("wrapper"), std::string::npos);
  EXPECT_NE(message_of("base_model.model.classifier.original_module.lora_A.weight").find("wrapper"), std::string::npos);
  EXPECT_NE(message_of("base_model.model.classifier.base_layer.weight").find("full tensor"), std::string::npos);
  EXPECT_NE(message_of("base_model.model.pre_classifier.weight").find("full tensor"), std::string::npos);
  // SOURCES.md: the original_module lora_B is all zeros, the modules_to_save one is trained.
  const TensorInfo& orig_b = a.weights().at("base_model.model.classifier.original_module.lora_B.weight");
  const std::vector<float> zeros = decode(a, orig_b);
  EXPECT_TRUE(std::all_of(zeros.begin(), zeros.end(), [](float f) { return f == 0.0f; }));
  const TensorInfo& saved_b = a.weights().at("base_model.model.classifier.modules_to_save.lora_B.weight");
  const std::vector<float> trained = decode(a, saved_b);
  EXPECT_TRUE(std::any_of(trained.begin(), trained.end(), [](float f) { return f != 0.0f; }));
  try {
    a.require_mergeable();
    ADD_FAILURE() << "kuntya adapter accepted as mergeable";
  } catch (const Error& e) {
    EXPECT_EQ(e.category(), ErrorCategory::kUnsupported);
    EXPECT_FALSE(e.tensor().empty());
    EXPECT_NE(std::string(e.what()).find(e.tensor()), std::string::npos);
  }
}

TEST(PeftRealAdapters, F32ValuesMatchIndependentDecoding) {
  SKIP_WITHOUT_FIXTURES();
  for (const auto& [folder, module] : std::vector<std::pair<std::string, std::string>>{
           {"ironhack-pr127-tiny-gpt2", "transformer.h.0.attn.c_attn"},
           {"fanyihan-max-gemma3-270m-logo", "model.layers.17.self_attn.v_proj"}}) {
    SCOPED_TRACE(folder);
    const PeftAdapter a = PeftAdapter::open(kFixtures + "/" + folder);
    const LoraModule* m = a.find(module);
    ASSERT_NE(m, nullptr);
    const std::vector<std::uint8_t> raw = raw_tensor_bytes(a.weights().path(), m->b->name);
    ASSERT_EQ(raw.size(), m->b->numel() * 4);
    std::vector<float> expected(raw.size() / 4);
    for (std::size_t i = 0; i < expected.size(); ++i) {
      const std::uint32_t bits = std::uint32_t{raw[4 * i]} | std::uint32_t{raw[4 * i + 1]} << 8 |
                                 std::uint32_t{raw[4 * i + 2]} << 16 | std::uint32_t{raw[4 * i + 3]} << 24;
      expected[i] = std::bit_cast<float>(bits);
    }
    EXPECT_EQ(decode(a, *m->b), expected);
    // read_matrix (row-major [out, r]) agrees element by element.
    const Eigen::MatrixXd b = read_matrix(a.weights(), m->b->name);
    ASSERT_EQ(static_cast<std::uint64_t>(b.rows()), m->b->shape[0]);
    for (Eigen::Index i = 0; i < b.rows(); ++i)
      for (Eigen::Index j = 0; j < b.cols(); ++j)
        EXPECT_EQ(b(i, j), static_cast<double>(expected[static_cast<std::size_t>(i * b.cols() + j)]));
  }
}

TEST(PeftRealAdapters, HalfPrecisionValuesMatchIndependentDecoding) {
  SKIP_WITHOUT_FIXTURES();
  {  // BF16: the upper half of an f32
    const PeftAdapter a = PeftAdapter::open(kFixtures + "/guilhermmeabreu-opt-125m-bf16");
    const LoraModule* m = a.find("model.decoder.layers.0.self_attn.q_proj");
    ASSERT_NE(m, nullptr);
    for (const TensorInfo* t : {m->a, m->b}) {
      const std::vector<std::uint8_t> raw = raw_tensor_bytes(a.weights().path(), t->name);
      std::vector<float> expected(raw.size() / 2);
      for (std::size_t i = 0; i < expected.size(); ++i)
        expected[i] = std::bit_cast<float>((std::uint32_t{raw[2 * i]} | std::uint32_t{raw[2 * i + 1]} << 8) << 16);
      EXPECT_EQ(decode(a, *t), expected) << t->name;
    }
  }
  {  // F16
    const PeftAdapter a = PeftAdapter::open(kFixtures + "/bk7195-open-calm-1b-fp16");
    const LoraModule* m = a.find("gpt_neox.layers.0.attention.query_key_value");
    ASSERT_NE(m, nullptr);
    for (const TensorInfo* t : {m->a, m->b}) {
      const std::vector<std::uint8_t> raw = raw_tensor_bytes(a.weights().path(), t->name);
      std::vector<float> expected(raw.size() / 2);
      for (std::size_t i = 0; i < expected.size(); ++i)
        expected[i] = half_to_float(static_cast<std::uint16_t>(raw[2 * i] | raw[2 * i + 1] << 8));
      EXPECT_EQ(decode(a, *t), expected) << t->name;
    }
  }
}

}  // namespace pwmerge::test
