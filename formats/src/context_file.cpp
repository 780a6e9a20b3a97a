#include <pwmerge/formats/context_file.h>

#include <pwmerge/error.h>

#include <algorithm>
#include <cstring>

namespace pwmerge {
namespace {

[[noreturn]] void bad(const std::string& path, const std::string& tensor, const std::string& detail) {
  throw_tensor_error(ErrorCategory::kFormat, path, tensor, detail);
}

}  // namespace

const LayerContext* EpisodeContext::find(const std::string& layer) const {
  if (shared()) return &layers.front();
  for (const auto& l : layers)
    if (l.layer == layer) return &l;
  return nullptr;
}

ContextFile ContextFile::open(const std::string& path) {
  ContextFile out(SafetensorsFile::open(path));
  const TensorInfo* labels = nullptr;
  std::vector<const TensorInfo*> contexts;
  for (const auto& t : out.file_.tensors()) {
    if (t.name == "mask") out.mask_ = &t;
    else if (t.name == "labels") labels = &t;
    else if (t.name == kSharedContextName || (t.name.rfind(kContextPrefix, 0) == 0 && t.name.size() > kContextPrefix.size()))
      contexts.push_back(&t);
    else
      bad(path, t.name, "unexpected tensor in a context file (expected context, context.<layer>, mask or labels)");
  }
  if (contexts.empty()) throw_error(ErrorCategory::kFormat, path, "no context tensor (expected context or context.<layer>)");
  std::sort(contexts.begin(), contexts.end(), [](const TensorInfo* a, const TensorInfo* b) { return a->name < b->name; });
  const bool has_shared = contexts.front()->name == kSharedContextName;
  if (has_shared && contexts.size() > 1)
    bad(path, contexts[1]->name, "a shared 'context' and per-layer contexts cannot be mixed in one file");

  const TensorInfo& first = *contexts.front();
  if (first.shape.size() != 2 && first.shape.size() != 3)
    bad(path, first.name, "expected shape [P, d_in] or [E, P, d_in], got " + shape_to_string(first.shape));
  out.batched_ = first.shape.size() == 3;
  out.episodes_ = out.batched_ ? first.shape[0] : 1;
  out.tokens_ = first.shape[out.batched_ ? 1 : 0];
  const std::string expected_lead = out.batched_ ? "[" + std::to_string(out.episodes_) + ", " + std::to_string(out.tokens_) + ", d_in]"
                                                 : "[" + std::to_string(out.tokens_) + ", d_in]";
  for (const TensorInfo* t : contexts) {
    if (!is_floating(t->dtype))
      bad(path, t->name, "context values must be F32, F16, BF16 or F64, got " + std::string(dtype_name(t->dtype)));
    const bool same_lead = t->shape.size() == first.shape.size() &&
                           std::equal(first.shape.begin(), first.shape.end() - 1, t->shape.begin());
    if (!same_lead) bad(path, t->name, "expected shape " + expected_lead + " like " + first.name + ", got " + shape_to_string(t->shape));
    if (t->shape.back() == 0) bad(path, t->name, "context width d_in is 0");
    out.layers_.push_back({has_shared ? std::string() : t->name.substr(kContextPrefix.size()), t, t->shape.back()});
  }
  if (out.episodes_ == 0) bad(path, first.name, "the batch holds no episode (E = 0)");
  if (out.tokens_ == 0) bad(path, first.name, "the context holds no token (P = 0)");

  if (out.mask_) {
    const Shape expected = out.batched_ ? Shape{out.episodes_, out.tokens_} : Shape{out.tokens_};
    if (out.mask_->dtype != Dtype::kU8 && out.mask_->dtype != Dtype::kBOOL)
      bad(path, "mask", "expected dtype U8 or BOOL, got " + std::string(dtype_name(out.mask_->dtype)));
    if (out.mask_->shape != expected)
      bad(path, "mask", "expected shape " + shape_to_string(expected) + " (the contexts' leading dimensions), got " +
                            shape_to_string(out.mask_->shape));
  }
  if (labels) {
    if (!out.batched_) bad(path, "labels", "labels need batched contexts [E, P, d_in]");
    if (labels->dtype != Dtype::kI64) bad(path, "labels", "expected dtype I64, got " + std::string(dtype_name(labels->dtype)));
    if (labels->shape != Shape{out.episodes_})
      bad(path, "labels", "expected shape [" + std::to_string(out.episodes_) + "], got " + shape_to_string(labels->shape));
    std::vector<std::int64_t> values(out.episodes_);
    out.file_.read_into(*labels, std::as_writable_bytes(std::span(values)));
    out.labels_ = std::move(values);  // little-endian on every platform pwmerge builds for
  }
  return out;
}

std::vector<std::string> ContextFile::layer_names() const {
  std::vector<std::string> names;
  for (const auto& l : layers_) names.push_back(l.layer);
  return names;
}

EpisodeContext ContextFile::episode(std::uint64_t episode) const {
  PWM_ASSERT(episode < episodes_);
  EpisodeContext out;
  out.tokens = tokens_;
  for (const auto& l : layers_) {
    const std::uint64_t count = tokens_ * l.width;                 // bounded by the tensor's validated size
    const std::uint64_t bytes = l.tensor->byte_size() / episodes_;  // one episode's slice
    std::vector<std::byte> raw(bytes);
    file_.read_into(*l.tensor, raw, episode * bytes);
    LayerContext layer{l.layer, l.width, std::vector<float>(count)};
    decode_to_float(l.tensor->dtype, raw, layer.values);
    out.layers.push_back(std::move(layer));
  }
  if (mask_) {
    out.mask.resize(tokens_);
    file_.read_into(*mask_, std::as_writable_bytes(std::span(out.mask)), episode * tokens_);
  }
  return out;
}

}  // namespace pwmerge
